"""uam-train-imitation (DAgger on the batched core) and uam-train-centralized --init-from, tiny runs."""

import csv
import importlib
import json
from pathlib import Path

import numpy as np
import pytest
from inprocess import run_main

pytest.importorskip("sb3_contrib")

import uam  # noqa: E402
from uam_baselines.controllers.learned import load_centralized  # noqa: E402
from uam_baselines.controllers.registry import make_controller  # noqa: E402
from uam_baselines.evaluation.evaluate import evaluate  # noqa: E402
from uam_baselines.evaluation.runner import Condition, scenarios_for  # noqa: E402
from uam_baselines.learn.imitation import IMITATION_COLUMNS, make_expert  # noqa: E402
from uam_baselines.policies.policy_io import read_tensors  # noqa: E402

TINY = [
    "--steps",
    "4096",
    "--n-envs",
    "16",
    "--steps-per-round",
    "128",
    "--eval-episodes",
    "20",
    "--n-epochs",
    "1",
    "--batch-size",
    "256",
    "--net-arch",
    "32",
    "32",
    "--embed",
    "16",
    "--heads",
    "2",
    "--layers",
    "1",
    "--seed",
    "3",
    "--no-progress",
]
COMPLIANCE_DELAY = '{"observation": "compliance", "objective": "delay"}'


def cli(module, *args, timeout=None):
    """The command in this process (tests/inprocess.py); ``timeout`` is not used."""
    return run_main(module, *args)


def strict_json(path: Path) -> dict:
    def refuse(c):
        raise ValueError(f"{path} holds {c}, which is not JSON")

    return json.loads(Path(path).read_text(), parse_constant=refuse)


@pytest.fixture(scope="module")
def dagger(tmp_path_factory):
    out = tmp_path_factory.mktemp("imitation") / "run"
    r = cli("train_imitation", "--out", str(out), *TINY)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Traceback" not in r.stderr
    return out


def test_tiny_run_writes_card_log_and_policies(dagger):
    card = strict_json(dagger / "card.json")
    assert card["status"] == "done" and card["kind"] == "centralized" and card["algorithm"] == "MaskablePPO"
    assert card["env_kwargs"] == {"observation": "compliance", "objective": "delay"}
    assert card["observation_shape"] == [50] and card["n_actions"] == 21
    assert card["policy"]["net_arch"] == {"pi": [], "vf": [32, 32]} and card["policy"]["activation"] == "relu"
    fe = {"class": "SlotAttention", "slots": 10, "embed": 16, "heads": 2, "layers": 1}
    assert card["policy"]["features_extractor"] == fe
    assert card["timesteps"] == 4096 and card["rounds_done"] == 2  # 4096 / (16 x 128)
    assert card["recipe"]["expert"] == "fcfs-blockage" and card["recipe"]["seed"] == 3
    with open(dagger / "evaluations.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == IMITATION_COLUMNS
    assert [int(r["timesteps"]) for r in rows] == [2048, 4096]
    assert [float(r["expert_share"]) for r in rows] == [1.0, 0.5]  # round 0 flies the expert only
    assert [int(r["samples"]) for r in rows] == [2048, 4096]
    for r in rows:
        assert 0.0 <= float(r["success_rate"]) <= 1.0 and float(r["invalid_share"]) == 0.0
    assert 0.0 <= float(rows[1]["accuracy"]) <= 1.0
    assert card["best_eval_mean_return"] == max(float(r["mean_return"]) for r in rows)
    for name in (
        "best_model.zip",
        "final_model.zip",
        "checkpoints/ckpt_2048_steps.zip",
        "checkpoints/ckpt_4096_steps.zip",
    ):
        assert (dagger / name).is_file(), name


def test_the_policy_loads_and_flies_the_compliance_env(dagger):
    ctl = make_controller(str(dagger / "best_model.zip"))
    assert ctl.kind == "centralized" and ctl.n_aircraft == 10 and ctl.masked
    assert ctl.env_kwargs == {"observation": "compliance", "objective": "delay"}
    scs = uam.sample_scenarios(8, 24, uam.traffic_preset("randomized"))
    assert any(s.blocked is not None for s in scs)
    recs = evaluate(ctl, scs)
    assert len(recs) == 24
    for r in recs:
        assert r["n_invalid"] == 0  # masked
        assert r["return"] == r["return_delay"]  # the card's env pays the delay objective
    # the same weights as what the card's last evaluation flew: the best round's return, reproduced
    with open(dagger / "evaluations.csv") as f:
        rows = list(csv.DictReader(f))
    from uam_baselines.learn.config import EVAL_SEED

    held_out = uam.sample_scenarios(EVAL_SEED, 20)
    again = np.mean([r["return"] for r in evaluate(ctl, held_out)])
    assert min(abs(again - float(r["mean_return"])) for r in rows) < 1e-9


@pytest.mark.parametrize(
    "args, flag",
    [
        (["--expert", "nope"], "--expert"),
        (["--expert-share", "1.0"], "--expert-share"),
        (["--expert-share", "-0.5"], "--expert-share"),
        (["--observation", "x"], "--observation"),
        (["--objective", "x"], "--objective"),
        (["--n-envs", "0"], "--n-envs"),
        (["--steps", "0"], "--steps"),
        (["--net-arch", "0"], "--net-arch"),
        (["--lr", "0"], "--lr"),
        (["--lr-final", "0"], "--lr-final"),
        (["--lr-final", "inf"], "--lr-final"),
        (["--command-weight", "0.5"], "--command-weight"),
        (["--tie-weight", "0"], "--tie-weight"),
        (["--noise", "1"], "--noise"),
        (["--noise", "-0.1"], "--noise"),
        (["--env", "parallel", "--expert", "fcfs-local", "--noise", "0.2"], "--noise"),
        (["--disagree-weight", "0.5"], "--disagree-weight"),
        (["--disagree-weight", "inf"], "--disagree-weight"),
        (["--env", "parallel", "--expert", "fcfs-local", "--disagree-weight", "2"], "--disagree-weight"),
        (["--hard-episodes", "-1"], "--hard-episodes"),
        (["--hard-weight", "0.5"], "--hard-weight"),
        (["--hard-weight", "inf"], "--hard-weight"),
        (["--hard-window", "0"], "--hard-window"),
        (["--expert-policy", "nowhere.zip", "--expert", "tbs-lookahead"], "--expert-policy"),
        (["--expert-policy", "SHIPPED"], "--expert-policy"),  # the default expert is not a look-ahead
        (["--env", "stream", "--expert", "tbs-defer", "--hard-episodes", "8"], "--hard-episodes"),
        (["--env", "parallel"], "--expert"),
        (["--env", "parallel", "--expert", "fcfs-local", "--layers", "-1"], "--layers"),
        (["--preset", "moon"], "--preset"),
        (["--init-from", "nowhere.zip"], "--init-from"),
        (["--init-from", "SHIPPED"], "--init-from"),  # an equivariant policy, the default encoder is attention
        (["--encoder", "equivariant", "--init-from", "SHIPPED"], "--init-from"),  # it reads 'cleared'
        (["--env", "parallel", "--expert", "fcfs-local", "--init-from", "SHIPPED"], "--init-from"),
    ],
)
def test_bad_imitation_flags_exit_2_naming_the_flag(tmp_path, capsys, monkeypatch, args, flag):
    main = importlib.import_module("uam_scripts.train_imitation").main
    shipped = Path(importlib.import_module("uam_baselines").__file__).parent / "pretrained" / "tbs_defer_dagger.zip"
    shipped = str(shipped)
    args = [shipped if a == "SHIPPED" else a for a in args]
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        main(["--out", str(tmp_path / "r"), *args, "--no-progress"])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert e.value.code == 2, err[-2000:]
    assert len(lines) == 1 and flag in lines[0], err
    assert not (tmp_path / "r").exists(), "created files before failing"


@pytest.mark.parametrize("observation", ["paper", "compliance"])
def test_every_listed_expert_can_be_built(observation):
    from uam_baselines.learn.imitation import DECENTRALIZED_EXPERTS, EXPERTS

    for name in EXPERTS:
        if name in DECENTRALIZED_EXPERTS:  # reads the ParallelEnv's observation, nothing else
            assert make_expert(name, "paper").kind == "decentralized"
            with pytest.raises(ValueError, match="observation"):
                make_expert(name, "compliance")
            continue
        if name == "tbs-defer-dagger-lookahead":  # its policy reads the cleared speeds
            with pytest.raises(ValueError, match="Lookahead.policies"):
                make_expert(name, observation)
            assert make_expert(name, "cleared").observation == "cleared"
            continue
        assert make_expert(name, observation).observation == observation


def test_random_valid_actions_are_valid_and_uniform():
    from uam_baselines.learn.imitation import _random_valid

    rng = np.random.default_rng(0)
    masks = np.zeros((20000, 5), dtype=bool)
    masks[:, 0] = True
    masks[:10000, [2, 4]] = True  # rows with three valid actions, then rows with the no-op only
    a = _random_valid(masks, rng)
    assert masks[np.arange(a.size), a].all()
    assert (a[10000:] == 0).all()
    share = np.bincount(a[:10000], minlength=5) / 10000
    assert np.allclose(share[[0, 2, 4]], 1 / 3, atol=0.02), share


def test_noise_flies_random_actions_and_keeps_the_experts_labels(tmp_path, monkeypatch):
    """--noise: the actions flown are partly random (the states after a mistake get into the data
    set), the labels stay the expert's, and the card says so."""
    imitation = importlib.import_module("uam_baselines.learn.imitation")
    told, labels, flown = [], [], []
    make = imitation.make_expert

    def recording_expert(*args, **kw):
        e = make(*args, **kw)
        act = e.act
        e.act = lambda obs, masks=None: told.append(np.array(act(obs, masks))) or told[-1]
        return e

    add = imitation._Dataset.add
    step = imitation.MergeVectorEnv.step_arrays
    monkeypatch.setattr(imitation, "make_expert", recording_expert)
    monkeypatch.setattr(
        imitation._Dataset, "add", lambda self, o, m, a, w: labels.append(a.copy()) or add(self, o, m, a, w)
    )
    monkeypatch.setattr(
        imitation.MergeVectorEnv, "step_arrays", lambda self, a: flown.append(a.copy()) or step(self, a)
    )
    out = tmp_path / "noisy"
    r = cli("train_imitation", "--out", str(out), *TINY, "--noise", "0.5", "--steps", "2048")
    assert r.returncode == 0, r.stderr[-3000:]
    assert strict_json(out / "card.json")["recipe"]["noise"] == 0.5
    train = len(flown)  # the rounds' steps (the evaluations fly through evaluate(), not step_arrays)
    assert train == 2048 // 16 and len(labels) == train
    for e, lab in zip(told[:train], labels):
        np.testing.assert_array_equal(e, lab)
    f, lab = np.concatenate(flown), np.concatenate(labels)
    # round 0 flies the expert: only the noise makes the flown action differ, about 1/2 * (1 - 1/valid)
    first = slice(0, 128 * 16 // 2)
    off = float((f[first] != lab[first]).mean())
    assert 0.2 < off < 0.5, off


def test_disagree_weight_weighs_the_states_the_policy_gets_wrong(tmp_path, monkeypatch):
    """--disagree-weight W: a state whose label differs from the policy's own greedy action (as the
    state is collected) weighs W in the loss, every other state 1; and the card says so."""
    imitation = importlib.import_module("uam_baselines.learn.imitation")
    greedy, stored = [], []
    pick = imitation._greedy
    add = imitation._Dataset.add
    monkeypatch.setattr(imitation, "_greedy", lambda p, o, m: greedy.append(pick(p, o, m)) or greedy[-1])
    monkeypatch.setattr(
        imitation._Dataset, "add", lambda self, o, m, a, w: stored.append((a.copy(), w.copy())) or add(self, o, m, a, w)
    )
    out = tmp_path / "weighted"
    r = cli("train_imitation", "--out", str(out), *TINY, "--disagree-weight", "3", "--steps", "2048")
    assert r.returncode == 0, r.stderr[-3000:]
    assert strict_json(out / "card.json")["recipe"]["disagree_weight"] == 3
    train = stored
    assert len(greedy) == len(train) == 2048 // 16  # asked on every step, round 0 too (the expert flies it)
    labels = np.concatenate([a for a, _ in train])
    weights = np.concatenate([w for _, w in train])
    wrong = np.concatenate(greedy[: len(train)]) != labels
    assert 0 < wrong.sum() < wrong.size  # a fresh network gets some right and some wrong
    np.testing.assert_array_equal(weights, np.where(wrong, 3.0, 1.0).astype(np.float32))


def test_resume_continues_with_the_aggregated_data_set(tmp_path):
    """A run saves its data set after every round; --resume continues with it (the states of the
    rounds done, then the new ones), and a data set of another round is not used."""
    out = tmp_path / "agg"
    per_round = 16 * 128
    r = cli("train_imitation", "--out", str(out), *TINY, "--steps", str(2 * per_round))
    assert r.returncode == 0, r.stderr[-3000:]
    with np.load(out / "dataset.npz") as z:
        assert int(z["rounds"]) == 2 and z["act"].shape == (2 * per_round,)
        first = z["obs"].copy()
    r = cli("train_imitation", "--out", str(out), *TINY, "--steps", str(3 * per_round), "--resume")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "data set of the 2 rounds done (4,096 states)" in r.stdout + r.stderr
    with np.load(out / "dataset.npz") as z:
        assert int(z["rounds"]) == 3 and z["act"].shape == (3 * per_round,)
        np.testing.assert_array_equal(z["obs"][: 2 * per_round], first)
    # a data set that is not of the newest checkpoint's round is not used
    with np.load(out / "dataset.npz") as z:
        stale = {k: z[k] for k in z.files}
    np.savez(out / "dataset.npz", **{**stale, "rounds": 1})
    r = cli("train_imitation", "--out", str(out), *TINY, "--steps", str(4 * per_round), "--resume")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "fresh data set: dataset.npz is of round 1" in r.stdout + r.stderr
    with np.load(out / "dataset.npz") as z:
        assert int(z["rounds"]) == 4 and z["act"].shape == (per_round,)


def test_hard_episodes_add_the_states_of_the_episodes_the_policy_loses(tmp_path):
    """--hard-episodes K: before the fit, the policy alone flies K fresh episodes and the expert the
    ones it loses; of those the expert wins, the policy's states of the last --hard-window s are
    in the data set with the expert's labels and weight --hard-weight, and evaluations.csv counts
    them. Checked against flying the starting policy and the expert independently."""
    imitation = importlib.import_module("uam_baselines.learn.imitation")
    base = [*TINY, "--steps", "2048", "--observation", "cleared", "--expert", "tbs-defer", "--accel", "1",
            "--blocked-share", "0.5"]  # fmt: skip
    start = tmp_path / "start"
    assert cli("train_imitation", "--out", str(start), *base).returncode == 0
    out = tmp_path / "hard"
    init = str(start / "final_model.zip")
    r = cli("train_imitation", "--out", str(out), *base, "--init-from", init, "--hard-episodes", "30",
            "--hard-weight", "5", "--hard-window", "20")  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    # the same 30 episodes (round 0's own seed, apart from the held-out ones) flown by the starting policy
    # (half with an aircraft that ignores commands: the expert loses some too)
    traffic = uam.TrafficParams(n_aircraft=10, blocked_share=0.5)
    scen = uam.sample_scenarios(imitation._round_seed(3, 1 << 20), 30, traffic)
    env = {"observation": "cleared", "accel": 1.0, "objective": "delay"}
    lost = [r for r in evaluate(load_centralized(init), scen, env) if not r["success"]]
    expert = make_expert("tbs-defer", "cleared", sector=uam.SectorParams(accel=1.0))
    won = evaluate(expert, [scen[r["episode"]] for r in lost], env)
    saved = [r for r, w in zip(lost, won) if w["success"]]
    assert 0 < len(saved) < len(lost) < 30  # some lost by the policy, and the expert wins some, not all
    with open(out / "evaluations.csv") as f:
        assert [(int(row["hard_lost"]), int(row["hard_saved"])) for row in csv.DictReader(f)] == [
            (len(lost), len(saved))
        ]
    with np.load(out / "dataset.npz") as z:
        w, obs, mask, act = z["w"], z["obs"], z["mask"], z["act"]
    hard = w == 5
    assert hard.sum() == sum(min(int(r["length"]), 20) for r in saved) and w.size == 2048 + hard.sum()
    assert set(np.unique(w[~hard]).tolist()) == {1.0}
    np.testing.assert_array_equal(act[hard], expert.act(obs[hard], mask[hard]))
    assert strict_json(out / "card.json")["recipe"]["hard_window"] == 20


def test_expert_policy_puts_a_policy_first_in_the_lookaheads_portfolio(tmp_path):
    """--expert tbs-lookahead --expert-policy FILE: the look-ahead over FILE's policy and the rules.
    With the shipped tbs_defer_dagger.zip it is tbs-defer-dagger-lookahead, decision for decision;
    a run's card records the file."""
    from uam_baselines.controllers.registry import make_rule, pretrained_path

    shipped = str(pretrained_path("tbs_defer_dagger"))
    sector = uam.SectorParams(accel=1.0)
    mine = make_expert("tbs-lookahead", "cleared", sector=sector, first=shipped)
    theirs = make_rule("tbs-defer-dagger-lookahead", observation="cleared", sector=sector)
    assert [type(p).__name__ for p in mine.policies] == [type(p).__name__ for p in theirs.policies]
    scen = uam.sample_scenarios(2023, 6)
    env = {"observation": "cleared", "accel": 1.0}
    a, b = evaluate(mine, scen, env), evaluate(theirs, scen, env)
    assert [(r["success"], r["return"], r["n_actions"]) for r in a] == [
        (r["success"], r["return"], r["n_actions"]) for r in b
    ]
    out = tmp_path / "la"
    args = ["--steps", "1024", "--n-envs", "8", "--steps-per-round", "128", "--eval-episodes", "4", "--no-progress",
            "--observation", "cleared", "--encoder", "equivariant", "--accel", "1"]  # fmt: skip
    r = cli("train_imitation", "--out", str(out), *args, "--expert", "tbs-lookahead", "--expert-policy", shipped)
    assert r.returncode == 0, r.stderr[-3000:]
    assert strict_json(out / "card.json")["recipe"]["expert_policy"] == shipped


def test_init_from_starts_the_rounds_from_the_files_weights(dagger, tmp_path):
    """--init-from loads the policy before round 0: at a negligible learning rate the run ends where
    the file started (a fresh network of the same seed would not), and the card says where from."""
    start = str(dagger / "best_model.zip")
    out = tmp_path / "warm"
    r = cli("train_imitation", "--out", str(out), *TINY, "--init-from", start, "--lr", "1e-12")
    assert r.returncode == 0, r.stderr[-3000:]
    assert strict_json(out / "card.json")["recipe"]["init_from"] == start
    before, after = read_tensors(start), read_tensors(out / "final_model.zip")
    cold = tmp_path / "cold"
    assert cli("train_imitation", "--out", str(cold), *TINY, "--lr", "1e-12").returncode == 0
    fresh = read_tensors(cold / "final_model.zip")
    for k in ("features_extractor.embed_in.weight", "action_net.weight"):
        warm = float((after[k] - before[k]).norm() / before[k].norm())
        away = float((fresh[k] - before[k]).norm() / before[k].norm())
        assert warm < 1e-6 < 1e-2 < away, (k, warm, away)


def test_fine_tune_from_the_imitation_policy(dagger, tmp_path):
    out = tmp_path / "ft"
    r = cli(
        "train_centralized",
        "--init-from",
        str(dagger / "best_model.zip"),
        "--masked",
        "--env-kwargs",
        COMPLIANCE_DELAY,
        "--recipe",
        "fast",
        "--steps",
        "2048",
        "--n-envs",
        "8",
        "--n-steps",
        "64",
        "--batch-size",
        "64",
        "--lr",  # the paper's rate (the fast recipe's 1e-3 is for its minibatches of 4096)
        "3e-4",
        "--eval-freq",
        "1024",
        "--eval-episodes",
        "10",
        "--no-progress",
        "--out",
        str(out),
    )
    assert r.returncode == 0, r.stderr[-3000:]
    init = strict_json(dagger / "card.json")
    card = strict_json(out / "card.json")
    assert card["status"] == "done" and card["algorithm"] == "MaskablePPO"
    assert card["policy"]["net_arch"] == init["policy"]["net_arch"] == {"pi": [], "vf": [32, 32]}
    assert card["policy"]["features_extractor"] == init["policy"]["features_extractor"]
    assert card["policy"]["activation"] == init["policy"]["activation"] == "relu"
    assert card["observation_shape"] == [50]
    assert card["recipe"]["init_from"] == str(dagger / "best_model.zip")
    assert card["recipe"]["env_kwargs"] == {"observation": "compliance", "objective": "delay"}
    with open(out / "evaluations.csv") as f:
        assert [int(x["timesteps"]) for x in csv.DictReader(f)] == [1024, 2048]
    # the network started from the imitation's weights: same layers, trained a little
    before, after = read_tensors(dagger / "best_model.zip"), read_tensors(out / "final_model.zip")
    assert {k: tuple(v.shape) for k, v in before.items()} == {k: tuple(v.shape) for k, v in after.items()}
    for k in ("features_extractor.embed_in.weight", "mlp_extractor.value_net.0.weight"):
        rel = float((after[k] - before[k]).norm() / before[k].norm())
        # a fresh orthogonal init would be ~sqrt(2) away; 2048 steps of PPO move it a few per cent
        assert 0.0 < rel < 0.3, (k, rel)
    # the fine-tuned policy loads and flies as any policy file
    ctl = make_controller(str(out / "best_model.zip"))
    assert ctl.env_kwargs == {"observation": "compliance", "objective": "delay"}
    recs = evaluate(ctl, uam.sample_scenarios(1, 8))
    assert all(x["return"] == x["return_delay"] for x in recs)


@pytest.mark.parametrize(
    "args",
    [
        ["--masked"],  # the paper's observation: the policy reads the compliance one
        ["--masked", "--env-kwargs", '{"observation": "paper"}'],
        ["--env-kwargs", COMPLIANCE_DELAY],  # PPO, not MaskablePPO
        ["--masked", "--env-kwargs", COMPLIANCE_DELAY, "--n-aircraft", "5"],
        ["--masked", "--env-kwargs", COMPLIANCE_DELAY, "--init-from-missing"],
    ],
    ids=["paper-obs", "paper-obs-explicit", "not-masked", "n-aircraft", "missing-file"],
)
def test_init_from_mismatch_exits_2_naming_the_flag(dagger, tmp_path, capsys, monkeypatch, args):
    main = importlib.import_module("uam_scripts.train_centralized").main
    monkeypatch.chdir(tmp_path)
    policy = str(dagger / "best_model.zip")
    if "--init-from-missing" in args:
        args = [a for a in args if a != "--init-from-missing"]
        policy = str(tmp_path / "nowhere.zip")
    with pytest.raises(SystemExit) as e:
        main(["--out", str(tmp_path / "r"), "--init-from", policy, *args, "--no-progress"])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert e.value.code == 2, err[-2000:]
    assert len(lines) == 1 and "--init-from" in lines[0], err
    assert not (tmp_path / "r").exists(), "created files before failing"


@pytest.mark.parametrize("accel, vehicles", [(None, None), (1.0, None), (1.0, "bluesky")])
def test_ship_copies_the_run_and_evaluates_it_under_its_cards_dynamics(dagger, tmp_path, monkeypatch, accel,
                                                                       vehicles):  # fmt: skip
    """python -m uam_scripts.ship into a stand-in pretrained folder: the model, the curve and the
    card, whose evaluation is the one flown under the card's acceleration (None: instant) and in
    the recipe's vehicle mix (None: the paper's one vehicle)."""
    import shutil

    from uam.metrics import summarize
    from uam_baselines.policies.cards import read_card, write_card
    from uam_scripts import ship

    run = tmp_path / "run"
    shutil.copytree(dagger, run)
    card = read_card(run / "card.json")
    if accel is not None:
        card["env_kwargs"] = {**card["env_kwargs"], "accel": accel}
    card["recipe"] = {**card["recipe"], "vehicles": vehicles}
    write_card(run / "card.json", card)
    monkeypatch.setattr(ship, "PRETRAINED", tmp_path / "pretrained")
    (tmp_path / "pretrained").mkdir()
    ship.main(["--run", str(run), "--name", "mine", "--episodes", "40", "--workers", "1"])
    for f in ("mine.zip", "mine.json", "mine.evaluations.csv"):
        assert (tmp_path / "pretrained" / f).exists(), f
    shipped = read_card(tmp_path / "pretrained" / "mine.json")
    ev = shipped["evaluation"]
    assert shipped["shipped_model"] == "best_model" and ev["episodes"] == 40 and ev["accel"] == accel
    assert ev.get("vehicles") == vehicles
    # the same episodes flown here, under the card's dynamics and vehicles, give the card's figures
    ctl = make_controller(str(tmp_path / "pretrained" / "mine.zip"))
    cond = Condition(seed=2023, episodes=40, accel=accel, vehicles=vehicles)
    want = summarize(evaluate(ctl, scenarios_for(cond), env_kwargs={**ctl.env_kwargs, **cond.env_kwargs}))
    assert ev["success_rate"] == want["success_rate"] and ev["mean_length"] == want["mean_length"]


def test_ship_takes_a_checkpoint_of_a_stopped_run_only_when_asked(dagger, tmp_path, monkeypatch, capsys):
    """ship --model ckpt_STEPS copies that checkpoint; a run whose card says 'interrupted' ships only
    with --interrupted, and keeps its status; a bad --model exits 2 naming the flag."""
    import shutil

    from uam_baselines.policies.cards import read_card, write_card
    from uam_scripts import ship

    run = tmp_path / "run"
    shutil.copytree(dagger, run)
    card = read_card(run / "card.json")
    write_card(run / "card.json", {**card, "status": "interrupted"})
    monkeypatch.setattr(ship, "PRETRAINED", tmp_path / "pretrained")
    (tmp_path / "pretrained").mkdir()
    base = ["--run", str(run), "--name", "mine", "--episodes", "10", "--workers", "1"]
    with pytest.raises(SystemExit, match="interrupted"):
        ship.main([*base, "--model", "ckpt_2048"])
    for bad in ("ckpt_7", "best"):
        with pytest.raises(SystemExit) as e:
            ship.main([*base, "--model", bad])
        assert e.value.code == 2 and "--model" in capsys.readouterr().err
    assert not (tmp_path / "pretrained" / "mine.zip").exists()
    ship.main([*base, "--model", "ckpt_2048", "--interrupted"])
    shipped = read_card(tmp_path / "pretrained" / "mine.json")
    assert shipped["shipped_model"] == "checkpoints/ckpt_2048_steps" and shipped["status"] == "interrupted"
    got = (tmp_path / "pretrained" / "mine.zip").read_bytes()
    assert got == (run / "checkpoints" / "ckpt_2048_steps.zip").read_bytes()


def test_a_caught_signal_stops_the_fit_at_once():
    """Ctrl-C during a round's fit stops after the current minibatch (a stream round's fit and
    evaluation took minutes, and the signal waited for both)."""
    from types import SimpleNamespace

    import torch
    from sb3_contrib import MaskablePPO

    from uam_baselines.learn import imitation

    env = uam.CentralizedMergeEnv(n_aircraft=3)
    policy = MaskablePPO("MlpPolicy", env, policy_kwargs={"net_arch": [8]}, seed=0).policy
    opt = torch.optim.Adam(policy.parameters(), lr=1e-3)
    data = imitation._Dataset(1000, 9, 7)
    rng = np.random.default_rng(0)
    data.add(rng.uniform(-1, 1, (256, 9)).astype(np.float32), np.ones((256, 7), bool), rng.integers(7, size=256),
             np.ones(256, np.float32))  # fmt: skip
    cfg = imitation.ImitationConfig(n_aircraft=3, batch_size=32, n_epochs=4, max_updates=20)
    assert imitation._fit(policy, opt, data, cfg, rng, SimpleNamespace(signum=None)) == 20
    assert imitation._fit(policy, opt, data, cfg, rng, SimpleNamespace(signum=2)) == 0
