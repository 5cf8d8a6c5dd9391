"""The shipped robust policy: loads from its card, builds its env from the card, and flies every
condition of issue 10's targets (small samples here; the full figures are in its card and the report)."""

import gymnasium
import numpy as np
import pytest

import uam
from uam.metrics import summarize
from uam_baselines.controllers.registry import CONTROLLERS, DEFAULT_COMPARISON, make_controller
from uam_baselines.controllers.rules import FCFS
from uam_baselines.evaluation import paper
from uam_baselines.evaluation.evaluate import evaluate
from uam_baselines.evaluation.runner import scenarios_for

# (kind, value, episodes, floor): floors well under the measured rates (card "targets"), above what a
# policy that ignores the compliance features or the traffic would reach
CONDITIONS = [
    ("baseline", None, 100, 0.97),
    ("lambda", 5.0, 40, 0.9),
    ("lambda", 10.0, 40, 0.9),
    ("lambda", 14.0, 40, 0.9),
    ("lambda", 20.0, 40, 0.9),
    ("routes", 2, 40, 0.9),
    ("routes", 4, 40, 0.9),
    ("routes", 6, 40, 0.9),
    ("speed", 90.0, 40, 0.9),
]


BLOCKED_FLOOR = 0.9  # measured 98.2 % on 6000 episodes (card "targets"); FCFS 88.4 %


@pytest.fixture(scope="module")
def robust():
    return make_controller("robust")


def test_robust_is_registered_and_compared_by_default():
    assert CONTROLLERS["robust"].stem == "robust"
    assert "robust" in DEFAULT_COMPARISON and "fcfs-blockage" in DEFAULT_COMPARISON


def test_card_names_the_env_it_flies(robust):
    assert robust.env_kwargs["observation"] == "compliance"
    assert robust.model.observation_space.shape == (50,)
    assert robust.model.spec.features_extractor["class"] == "SlotAttention"


@pytest.mark.parametrize("kind,value,episodes,floor", CONDITIONS)
def test_flies_every_condition(robust, kind, value, episodes, floor):
    cond = paper.condition(kind, value, seed=777, episodes=episodes)
    s = summarize(evaluate(robust, scenarios_for(cond)))
    assert s["success_rate"] >= floor, (kind, value, s["success_rate"])
    assert s["invalid_share"] == 0.0


def test_blocked_beats_fcfs_on_the_same_scenarios(robust):
    cond = paper.condition("blocked", None, seed=777, episodes=200)
    sc = scenarios_for(cond)
    mine = summarize(evaluate(robust, sc))["success_rate"]
    fcfs = summarize(evaluate(FCFS(), sc))["success_rate"]
    assert mine >= BLOCKED_FLOOR and mine > fcfs, (mine, fcfs)


def test_flies_the_single_env_built_from_its_card(robust):
    env = gymnasium.make("uam/Merge-v0", **robust.env_kwargs)
    obs, _ = env.reset(seed=12, options={"scenario": uam.sample_scenarios(12, 1)[0].with_blocked(3)})
    done = False
    while not done:
        a = robust.act(obs[None], env.unwrapped.action_masks()[None])[0]
        obs, _, done, _, info = env.step(int(a))
    assert info["success"] and info["n_invalid"] == 0
    # the blocked aircraft is commanded once, seen ignoring it, and left alone (FCFS keeps commanding it)
    assert 1 <= info["n_commands"][3] <= 2, info["n_commands"]
    assert np.isfinite(info["crossing_times"]).all()
