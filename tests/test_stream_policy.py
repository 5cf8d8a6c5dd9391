"""The size-free stream policy (SlotPolicy), DAgger in the stream, and uam-capacity."""

import csv
import json

import numpy as np
import pytest
from inprocess import run_main

pytest.importorskip("sb3_contrib")
torch = pytest.importorskip("torch")

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from sb3_contrib import MaskablePPO  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv  # noqa: E402

import uam  # noqa: E402
from uam.metrics import stream_metrics  # noqa: E402
from uam.params import SectorParams, StreamParams  # noqa: E402
from uam.stream import sample_streams  # noqa: E402
from uam.stream_env import MergeStreamEnv, MergeStreamVectorEnv  # noqa: E402
from uam_baselines.controllers.learned import load_centralized  # noqa: E402
from uam_baselines.controllers.registry import make_controller  # noqa: E402
from uam_baselines.evaluation.stream_centralized import fly_streams  # noqa: E402
from uam_baselines.policies.slots import SlotEquivariant, SlotPolicy  # noqa: E402
from uam_baselines.report.capacity import capacity_of  # noqa: E402


def cli(module, *args, timeout=None):
    """The command in this process (tests/inprocess.py); ``timeout`` is not used."""
    return run_main(module, *args)


@pytest.fixture(scope="module")
def policy():
    torch.manual_seed(0)
    env = DummyVecEnv([lambda: MergeStreamEnv(slots=10)])
    kw = dict(net_arch=[], features_extractor_class=SlotEquivariant, features_extractor_kwargs=dict(embed=16, heads=2))
    model = MaskablePPO(SlotPolicy, env, policy_kwargs=kw, device="cpu", seed=0)
    return model.policy


def _states(seed: int, slots: int, b: int = 4, steps: int = 150):
    """Stream observations and masks at a demand that fills the sector."""
    v = MergeStreamVectorEnv(b, slots=slots, demand=1500)
    obs, _ = v.reset(seed=seed)
    rule = make_controller("fcfs", env="uam/MergeStream-v0")
    for _ in range(steps):
        obs, *_ = v.step_arrays(rule.act(obs))
    return obs.copy(), v.action_masks()


def _outputs(policy, obs, masks):
    with torch.no_grad():
        o = torch.as_tensor(obs)
        logits = policy.get_distribution(o, action_masks=masks).distribution.logits
        return logits.numpy(), policy.predict_values(o).numpy()[:, 0]


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), slots=st.sampled_from([4, 10, 20]))
def test_output_does_not_depend_on_the_order_of_the_slots(policy, seed, slots):
    obs, masks = _states(seed % 50, slots, steps=120)
    perm = np.random.default_rng(seed).permutation(slots)
    b = obs.shape[0]
    obs_p = obs.reshape(b, slots, 3)[:, perm].reshape(b, -1)
    masks_p = np.concatenate([masks[:, :1], masks[:, 1:].reshape(b, slots, 2)[:, perm].reshape(b, -1)], axis=1)
    l0, v0 = _outputs(policy, obs, masks)
    l1, v1 = _outputs(policy, obs_p, masks_p)
    l0_p = np.concatenate([l0[:, :1], l0[:, 1:].reshape(b, slots, 2)[:, perm].reshape(b, -1)], axis=1)
    np.testing.assert_allclose(l1[masks_p], l0_p[masks_p], atol=1e-5)
    np.testing.assert_allclose(v1, v0, atol=1e-5)
    # and the greedy action commands the same aircraft
    a0, a1 = policy.act(obs, masks), policy.act(obs_p, masks_p)
    slot0 = np.where(a0 > 0, (a0 - 1) // 2, -1)
    slot1 = np.where(a1 > 0, perm[np.maximum((a1 - 1) // 2, 0)], -1)
    assert (slot0 == slot1).all() and (np.where(a0 > 0, (a0 - 1) % 2, -1) == np.where(a1 > 0, (a1 - 1) % 2, -1)).all()


def test_free_slots_change_nothing(policy):
    """The same aircraft in 10 slots or in the first 10 of 20: the same logits for them, the same value."""
    obs, masks = _states(3, 10)
    b = obs.shape[0]
    wide = np.zeros((b, 60), dtype=np.float32)
    wide[:, :30] = obs
    wmask = np.zeros((b, 41), dtype=bool)
    wmask[:, :21] = masks
    l0, v0 = _outputs(policy, obs, masks)
    l1, v1 = _outputs(policy, wide, wmask)
    np.testing.assert_allclose(l1[:, :21][masks], l0[masks], atol=1e-5)
    assert (l1[:, 21:] <= -1e7).all()  # the free slots' actions are masked out
    np.testing.assert_allclose(v1, v0, atol=1e-5)


def test_an_mlp_is_not_equivariant():
    """The property test can fail: the paper's MLP changes its output under a permutation."""
    torch.manual_seed(0)
    env = DummyVecEnv([lambda: MergeStreamEnv(slots=10)])
    p = MaskablePPO("MlpPolicy", env, device="cpu", seed=0).policy
    obs, masks = _states(1, 10)
    perm = np.roll(np.arange(10), 1)
    b = obs.shape[0]
    obs_p = obs.reshape(b, 10, 3)[:, perm].reshape(b, -1)
    masks_p = np.concatenate([masks[:, :1], masks[:, 1:].reshape(b, 10, 2)[:, perm].reshape(b, -1)], axis=1)
    l0, _ = _outputs(p, obs, masks)
    l1, _ = _outputs(p, obs_p, masks_p)
    l0_p = np.concatenate([l0[:, :1], l0[:, 1:].reshape(b, 10, 2)[:, perm].reshape(b, -1)], axis=1)
    assert np.abs(l1[masks_p] - l0_p[masks_p]).max() > 1e-4


def test_capacity_is_the_highest_demand_passing_with_every_lower_one():
    rows = [
        {"demand": 60, "losses": 0, "mean_delay": -30},
        {"demand": 300, "losses": 0, "mean_delay": -20},
        {"demand": 600, "losses": 1, "mean_delay": -10},
        {"demand": 900, "losses": 0, "mean_delay": 5},
    ]
    assert capacity_of(rows, 10.0) == 300
    assert capacity_of(rows[:2] + [{"demand": 600, "losses": 0, "mean_delay": 10.0}], 10.0) == 300
    assert capacity_of([{"demand": 60, "losses": 2, "mean_delay": 0}], 10.0) is None


@pytest.fixture(scope="module")
def stream_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("stream_dagger")
    args = ["--out", str(out), "--env", "stream", "--encoder", "equivariant", "--expert", "fcfs"]
    args += ["--observation", "paper", "--slots", "6", "--steps", "6144", "--n-envs", "8", "--steps-per-round", "256"]
    args += ["--eval-streams", "2", "--eval-horizon", "200", "--embed", "16", "--heads", "2", "--layers", "1"]
    args += ["--batch-size", "256", "--max-updates", "10", "--demand-min", "300", "--demand-max", "900"]
    r = cli("train_imitation", *args, "--no-progress")
    assert r.returncode == 0, r.stderr[-2000:]
    return out


def test_dagger_in_the_stream_writes_a_size_free_policy(stream_run):
    card = json.loads((stream_run / "card.json").read_text())
    assert card["env_id"] == "uam/MergeStream-v0" and card["stream"]["slots"] == 6
    assert card["policy"]["features_extractor"]["class"] == "SlotEquivariant"
    with open(stream_run / "evaluations.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 and all(r["los_per_flight_hour"] != "" for r in rows)
    ctl = load_centralized(stream_run / "best_model.zip")
    sector = SectorParams()
    for slots in (6, 10, 20):  # trained with 6 slots, flown with any
        stream = StreamParams(demand=600, slots=slots, horizon=300)
        recs = fly_streams(ctl, sample_streams(5, 2, stream), stream)
        m = stream_metrics(recs, sector)
        assert m["aircraft"] > 20 and m["throughput_per_hour"] > 0
    # and on the paper's episodes, whose N = 10 is not its training S
    env = uam.CentralizedMergeEnv()
    obs, _ = env.reset(seed=0)
    done, n = False, 0
    while not done:
        a = int(ctl.act(obs[None], env.action_masks()[None])[0])
        obs, _, done, _, info = env.step(a)
        n += 1
    assert n > 10 and info["success"] != info["collision"]  # a tiny policy: it flies, not necessarily well
    # and through the evaluator every CLI uses (uam-compare, ship): N = 10 is not refused as "trained for N = 6"
    from uam_baselines.evaluation.evaluate import evaluate

    recs = evaluate(ctl, uam.sample_scenarios(0, 5))
    assert len(recs) == 5 and all(r["success"] != r["collision"] for r in recs)


def test_a_fixed_size_policy_refuses_another_slot_count(stream_run, tmp_path):
    ctl = load_centralized("baselines/uam_baselines/pretrained/ppo_masked.zip")
    stream = StreamParams(demand=600, slots=20, horizon=100)
    with pytest.raises(ValueError, match="slots"):
        fly_streams(ctl, sample_streams(0, 1, stream), stream)


@pytest.mark.parametrize(
    "flags, needle",
    [
        (["--demand-min", "0"], "demand_min"),
        (["--demand-min", "2000", "--demand-max", "1000"], "demand_min"),
        (["--demand-max", "nan"], "demand_max"),
        (["--slots", "0"], "slots"),
        (["--eval-streams", "0"], "eval-streams"),
        (["--encoder", "transformer"], "encoder"),
        (["--env", "sea"], "env"),
    ],
)
def test_bad_stream_training_flags_exit_2(tmp_path, flags, needle):
    r = cli("train_imitation", "--out", str(tmp_path / "x"), "--env", "stream", *flags)
    assert r.returncode == 2, r.stderr
    assert needle.replace("_", "-") in r.stderr.replace("_", "-")
    assert "Traceback" not in r.stderr


def test_uam_capacity_tiny_sweep(tmp_path):
    out = tmp_path / "cap"
    args = ["--controllers", "none", "fcfs", "--demands", "600", "60", "--hours", "2", "--horizon", "400"]
    r = cli("capacity", *args, "--slots", "10", "--geometries", "figure2", "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr[-2000:]
    for f in ("points.csv", "capacity.csv", "paired.csv", "capacity.md", "capacity.json", "capacity.png"):
        assert (out / f).exists(), f
    with open(out / "points.csv") as f:
        pts = list(csv.DictReader(f))
    assert len(pts) == 4 and {float(p["demand"]) for p in pts} == {60.0, 600.0}
    fcfs = [p for p in pts if p["controller"] == "fcfs"]
    assert all(int(p["losses"]) == 0 for p in fcfs)
    assert float(next(p for p in fcfs if float(p["demand"]) == 600)["throughput_per_hour"]) > 300
    assert "| FCFS |" in r.stdout and "Capacity" in r.stdout


def test_uam_capacity_pairs_against_the_first_flown_without_fcfs(tmp_path):
    """A sweep of rules other than FCFS (a user's own selection) needs no --reference."""
    out = tmp_path / "cap"
    args = ["--controllers", "mvp", "none", "--demands", "60", "--hours", "1", "--horizon", "200"]
    r = cli("capacity", *args, "--slots", "10", "--geometries", "figure2", "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr[-2000:]
    with open(out / "paired.csv") as f:
        assert {row["reference"] for row in csv.DictReader(f)} == {"mvp"}


@pytest.mark.parametrize(
    "flags, needle",
    [
        (["--demands", "0"], "--demands"),
        (["--demands", "-5"], "--demands"),
        (["--demands", "nan"], "--demands"),
        (["--demands", "600", "600"], "--demands"),
        (["--hours", "0"], "--hours"),
        (["--slots", "0"], "--slots"),
        (["--horizon", "inf"], "--horizon"),
        (["--max-delay", "-1"], "--max-delay"),
        (["--geometries", "moon"], "--geometries"),
        (["--controllers", "foo"], "--controllers"),
        (["--reference", "mvp", "--controllers", "fcfs"], "--reference"),
        (["--policy", "/nonexistent/best_model.zip"], "--policy"),
    ],
)
def test_uam_capacity_bad_flags_exit_2(tmp_path, flags, needle):
    r = cli("capacity", *flags, "--out", str(tmp_path / "c"), timeout=120)
    assert r.returncode == 2, (r.returncode, r.stderr[-500:])
    assert needle in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "c").exists()


def test_uam_demo_stream_writes_a_gif(tmp_path):
    pytest.importorskip("PIL")
    out = tmp_path / "s.gif"
    r = cli("demo", "--stream", "--demand", "900", "--seconds", "60", "--out", str(out))
    assert r.returncode == 0, r.stderr[-1000:]
    assert out.stat().st_size > 1000 and "aircraft entered" in r.stdout and "0 losses" in r.stdout
    for flags, needle in (
        (["--controller", "masked", "--slots", "20"], "--slots"),
        (["--controller", "d2ma"], "decentralized"),
        (["--demand", "0"], "--demand"),
        (["--seconds", "0"], "--seconds"),
    ):
        r = cli("demo", "--stream", *flags, "--out", str(tmp_path / "x.gif"))
        assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr, (flags, r.stderr[-300:])


@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda c: c["policy"]["features_extractor"].update(per_slot=4), "per_slot"),
        (lambda c: c["policy"]["net_arch"].update(pi=[64]), "policy.net_arch"),
        (lambda c: c["policy"]["features_extractor"].update(heads=3), "embed"),
        (lambda c: c["policy"]["features_extractor"].update(extra=1), "features_extractor"),
    ],
)
def test_a_broken_stream_card_fails_naming_the_field(tmp_path, edit, needle):
    import shutil

    shutil.copy("baselines/uam_baselines/pretrained/stream.zip", tmp_path / "mine.zip")
    card = json.loads(open("baselines/uam_baselines/pretrained/stream.json").read())
    edit(card)
    (tmp_path / "mine.json").write_text(json.dumps(card))
    with pytest.raises(ValueError, match=needle):
        load_centralized(tmp_path / "mine.zip")


def test_ppo_fine_tuning_refuses_a_size_free_policy_naming_init_from(stream_run, tmp_path):
    args = ["--out", str(tmp_path / "ft"), "--masked", "--n-aircraft", "6", "--steps", "2048", "--no-progress"]
    r = cli("train_centralized", *args, "--init-from", str(stream_run / "best_model.zip"))
    assert r.returncode == 2 and "--init-from" in r.stderr and "SlotEquivariant" in r.stderr, r.stderr[-500:]
    assert "Traceback" not in r.stderr
