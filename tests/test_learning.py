"""Short seeded training runs must LEARN (in the spirit of SB3's identity tests).

The problem: N = 2 aircraft on the two fixed entry routes of the paper's Figure 2
sector (165 and 195 deg), Poisson(3 s) inter-arrival times floored at 3 s. Each
aircraft draws its route, so about half the episodes put both on one route (always
safe: same entry speed, >= 150 m apart) and half on different routes, where two
aircraft arriving in the same second or one second apart lose separation at the
merge point unless one of them changes speed. On the fixed held-out scenarios
below NoAction succeeds in 61 % of the episodes; speeding up one aircraft (or
slowing the other) solves them all. One entry route cannot make NoAction fail:
the sampler gives every aircraft the same entry speed, so the gap of two aircraft
on one route never shrinks without commands.

Each trainer flies a short run from a fixed seed and must beat both NoAction and
its own untrained (initial) network by ``MARGIN`` on the same 200 scenarios. The
initial network is checked because a random one can already be lucky (a constant
"speed up aircraft 0" solves this problem): the untrained centralized PPO networks
of seeds 4, 5, 9 and 10 succeed in every episode.

Measured (held-out seed 2024, 200 episodes; NoAction 0.61), with the recipes below
on seeds 0-11: centralized PPO and MaskablePPO reach 1.00 on every seed (PPO
already after 4,096 steps on seeds 0-5; the test trains 8,192); the decentralized
trainer reaches 1.00 on 11 seeds and 0.755 on seed 1 (every simultaneous arrival
lost: the two aircraft then see the same view but for their route angle). Seed 3
is used: its untrained networks succeed in 0.51 (PPO), 0.425 (MaskablePPO) and
0.335 (decentralized), its trained ones in 1.00 each.
"""

import pytest

import uam
from uam.metrics import summarize
from uam_baselines.controllers.learned import SB3Centralized, SB3Decentralized, load_centralized, load_decentralized
from uam_baselines.controllers.rules import NoAction
from uam_baselines.evaluation.evaluate import evaluate
from uam_baselines.learn.ppo_centralized import CentralizedConfig, make_vec_env, train_centralized
from uam_baselines.learn.ppo_decentralized import DecentralizedConfig, make_pool_vec_env, train_decentralized
from uam_baselines.learn.training import set_torch_threads

TRAFFIC = uam.TrafficParams(n_aircraft=2, inter_arrival_mean=3.0, min_inter_arrival=3.0, entry_angles=(165.0, 195.0))
TEST_SEED = 2024  # held-out scenarios (training traffic comes from the run's seed, evaluation during training off)
N_EPISODES = 200
SEED = 3
MARGIN = 0.25
"""Required lead over NoAction and over the untrained network (success rate)."""

NO_EVAL = dict(eval_freq=10**9, eval_episodes=1, checkpoint_freq=10**9)

CENTRALIZED = dict(
    n_aircraft=2,
    traffic=TRAFFIC,
    seed=SEED,
    total_timesteps=8192,
    n_steps=256,  # x 4 envs: 8 PPO updates
    # the paper's beta_s = -0.005 makes a quick collision (-10) cheaper than a long flight
    # 150 m behind another aircraft (about -4 a step): PPO then learns to collide
    # (0.51 after 8,192 steps, below NoAction); a tenth of it keeps the shaping and the lesson
    env_kwargs={"beta_s": -0.0005},
    **NO_EVAL,
)

DECENTRALIZED = dict(
    n_aircraft=2,
    traffic=TRAFFIC,
    seed=SEED,
    total_timesteps=24_000,
    n_steps=128,
    batch_size=512,
    n_slots=8,  # 4 sectors x 2 aircraft: never an overflow; x 2 envs x 128 steps = 2,048 a rollout
    n_sectors=4,
    learning_rate=1e-3,
    **NO_EVAL,
)


@pytest.fixture(scope="module")
def scenarios():
    return uam.sample_scenarios(TEST_SEED, N_EPISODES, TRAFFIC)


@pytest.fixture(scope="module")
def no_action(scenarios):
    return summarize(evaluate(NoAction(), scenarios, batch=N_EPISODES))["success_rate"]


def success(controller, scenarios) -> float:
    return summarize(evaluate(controller, scenarios, batch=N_EPISODES))["success_rate"]


def test_the_problem_needs_a_controller(no_action):
    # NoAction fails a clear share of the episodes, and there is room above it
    assert 0.4 <= no_action <= 0.75, no_action


def _untrained_centralized(cfg: CentralizedConfig) -> SB3Centralized:
    """The network the run starts from (run_training builds it the same way)."""
    set_torch_threads(1)
    if cfg.masked:
        from sb3_contrib import MaskablePPO as algo
    else:
        from stable_baselines3 import PPO as algo
    vec = make_vec_env(cfg)
    return SB3Centralized(algo("MlpPolicy", vec, **cfg.ppo_kwargs()), cfg.masked)


def _untrained_decentralized(cfg: DecentralizedConfig) -> SB3Decentralized:
    from stable_baselines3 import PPO

    set_torch_threads(1)
    return SB3Decentralized(PPO("MlpPolicy", make_pool_vec_env(cfg), **cfg.ppo_kwargs()), cfg.k)


def _check_learned(name, before, after, no_action):
    msg = f"{name}: untrained {before:.3f}, trained {after:.3f}, NoAction {no_action:.3f}"
    assert after >= no_action + MARGIN, msg
    assert after >= before + MARGIN, msg


@pytest.mark.parametrize("masked", [False, True], ids=["ppo", "masked"])
def test_centralized_short_run_beats_no_action(tmp_path, scenarios, no_action, masked):
    cfg = CentralizedConfig(masked=masked, **CENTRALIZED)
    before = success(_untrained_centralized(cfg), scenarios)
    card = train_centralized(cfg, tmp_path, progress_bar=False)
    assert card["status"] == "done" and card["timesteps"] >= cfg.total_timesteps
    after = success(load_centralized(tmp_path / "final_model.zip"), scenarios)
    _check_learned("MaskablePPO" if masked else "PPO", before, after, no_action)


def test_decentralized_short_run_beats_no_action(tmp_path, scenarios, no_action):
    cfg = DecentralizedConfig(**DECENTRALIZED)
    before = success(_untrained_decentralized(cfg), scenarios)
    card = train_decentralized(cfg, tmp_path, progress_bar=False)
    assert card["status"] == "done" and card["overflow_aircraft_steps"] == 0
    after = success(load_decentralized(tmp_path / "final_model.zip"), scenarios)
    _check_learned("decentralized", before, after, no_action)
