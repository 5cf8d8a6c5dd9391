"""FCFSBlockage: detects the aircraft that ignores commands and schedules around it (issue 10, item 4)."""

import json

import numpy as np
import pytest

from uam.metrics import summarize
from uam_baselines.controllers.registry import CONTROLLERS, DEFAULT_COMPARISON, make_controller
from uam_baselines.controllers.rules import FCFS, FCFSBlockage
from uam_baselines.evaluation.evaluate import evaluate
from uam_baselines.evaluation.runner import Condition, scenarios_for


class _Logged(FCFSBlockage):
    """Records, per call, the detected blocked slots and the actions sent."""

    def __init__(self):
        super().__init__()
        self.log = []

    def _act(self, st):
        out = super()._act(st)
        self.log.append((self.blocked.copy(), out.copy()))
        return out


@pytest.fixture(scope="module")
def blocked_scenarios():
    return scenarios_for(Condition(seed=2027, episodes=200, blocked="random"))


@pytest.mark.parametrize("k", [0, 3, 5, 11])
def test_detects_the_blocked_aircraft_and_never_commands_it_again(blocked_scenarios, k):
    sc = blocked_scenarios[k]
    ctl = _Logged()
    evaluate(ctl, [sc], batch=1)
    truth = int(np.flatnonzero(sc.blocked_mask)[0])
    flagged = [t for t, (b, _) in enumerate(ctl.log) if b[0].any()]
    assert flagged, "the blocked aircraft was never detected"
    for b, _ in ctl.log[flagged[0] :]:
        assert b[0].tolist() == [i == truth for i in range(sc.n_aircraft)]
    sent = [int(a[0]) for _, a in ctl.log]
    to_blocked = [t for t, a in enumerate(sent) if a in (2 * truth + 1, 2 * truth + 2)]
    assert to_blocked == [flagged[0] - 1]  # one command, the one that gave it away


def test_beats_fcfs_on_blocked_traffic(blocked_scenarios):
    fcfs = summarize(evaluate(FCFS(), blocked_scenarios))["success_rate"]
    ours = summarize(evaluate(FCFSBlockage(), blocked_scenarios))["success_rate"]
    assert ours >= fcfs + 0.05, (ours, fcfs)


def test_matches_fcfs_on_normal_traffic():
    sc = scenarios_for(Condition(seed=2027, episodes=100))
    fcfs = summarize(evaluate(FCFS(), sc))["success_rate"]
    ours = summarize(evaluate(FCFSBlockage(), sc))["success_rate"]
    assert ours >= fcfs


def test_memory_follows_episodes_not_rows(blocked_scenarios):
    """Rows that restart with a new episode or drop out at the end do not mix memories:
    the records do not depend on the batch size."""
    sc = blocked_scenarios[:40]
    whole = [json.dumps(r, sort_keys=True) for r in evaluate(FCFSBlockage(), sc, batch=40)]
    for batch in (7, 16):
        assert [json.dumps(r, sort_keys=True) for r in evaluate(FCFSBlockage(), sc, batch=batch)] == whole


def test_registered_and_in_the_default_comparison():
    # reported beside the robust policy it is the rival of (issue 10)
    assert isinstance(make_controller("fcfs-blockage"), FCFSBlockage)
    assert CONTROLLERS["fcfs-blockage"].kind == "rule"
    assert "fcfs-blockage" in DEFAULT_COMPARISON
