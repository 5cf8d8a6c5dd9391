"""Rule-based controllers meet their floors on small fixed-seed sets."""

import numpy as np
import pytest

import uam
from uam.metrics import summarize
from uam.params import StreamParams
from uam.stream import sample_streams
from uam_baselines.controllers.registry import RULE_NAMES, STREAM, make_controller
from uam_baselines.controllers.rules import FCFS, MVP, NoAction
from uam_baselines.evaluation.evaluate import evaluate
from uam_baselines.evaluation.stream_centralized import fly_streams


@pytest.fixture(scope="module")
def training_set():
    return uam.sample_scenarios(77, 300)


def test_no_action_is_the_paper_baseline(training_set):
    s = summarize(evaluate(NoAction(), training_set))
    assert 0.30 <= s["success_rate"] <= 0.46
    assert s["mean_crossing_time"] == 72.0 and s["n_commands"] == 0


def test_fcfs_training_distribution(training_set):
    s = summarize(evaluate(FCFS(), training_set))
    assert s["success_rate"] == 1.0
    assert s["mean_crossing_time"] <= 43.0
    assert s["invalid_share"] == 0.0


@pytest.mark.parametrize(
    "traffic",
    [uam.TrafficParams(inter_arrival_mean=10.0), uam.TrafficParams(n_routes_choices=(6,))],
    ids=["lambda10", "6routes"],
)
def test_fcfs_harder_traffic(traffic):
    s = summarize(evaluate(FCFS(), uam.sample_scenarios(78, 200, traffic)))
    assert s["success_rate"] >= 0.99


def test_mvp_resolves_most_conflicts(training_set):
    s = summarize(evaluate(MVP(), training_set))
    base = summarize(evaluate(NoAction(), training_set))
    assert s["success_rate"] >= 0.95 > base["success_rate"]
    assert s["mean_crossing_time"] < 50.0


def test_rules_use_only_the_observation():
    """The same observation gives the same command, whatever env it came from."""
    env = uam.CentralizedMergeEnv()
    obs, _ = env.reset(seed=2)
    for _ in range(40):
        obs, *_ = env.step(int(FCFS().act(obs[None])[0]))
    for rule in (FCFS(), MVP()):
        a = rule.act(np.stack([obs, obs]))
        assert a[0] == a[1] and 0 <= a[0] <= 20


def test_rule_parameters_are_validated():
    with pytest.raises(ValueError, match="^FCFS.headway must be > 0 s"):
        FCFS(headway=0)
    with pytest.raises(ValueError, match="^MVP.r_protect must be > 0 m"):
        MVP(r_protect=-5)


def test_the_registry_makes_each_rule_for_the_env_it_flies():
    import gymnasium

    for name in RULE_NAMES:
        assert make_controller(name).order == "slot"  # the paper's episodes: slot = arrival order
        assert make_controller(name, env=STREAM).order == "merge"  # the stream recycles slots
    assert make_controller("fcfs-blockage", env=STREAM).observation == "compliance"
    assert make_controller("fcfs", env=gymnasium.make("uam/MergeStream-v0")).order == "merge"
    assert make_controller("fcfs", env=gymnasium.make("uam/Merge-v0")).order == "slot"
    with pytest.raises(ValueError, match=r"^env must be one of \['uam/Merge-v0', 'uam/MergeStream-v0'\]"):
        make_controller("fcfs", env="uam/Nope-v0")


def test_a_stream_refuses_a_rule_made_for_the_papers_episodes():
    stream = StreamParams(demand=600.0)
    hour = sample_streams(0, 1, stream)
    with pytest.raises(ValueError, match=r"^FCFS\.order must be 'merge' in a stream .*; got 'slot'$"):
        fly_streams(make_controller("fcfs"), hour, stream)
    # the registry's stream FCFS flies the default hour at 600/h without a loss of separation
    assert fly_streams(make_controller("fcfs", env=STREAM), hour, stream)[0]["n_los"] == 0
