"""The report's conditions and paper figures each come from one place (uam_baselines.evaluation.paper);
the "Training in minutes" and "Across training seeds" sections from small synthetic logs."""

import csv
import math
from dataclasses import replace

import pytest

from uam.metrics import across_seeds
from uam.scenario import traffic_preset
from uam_baselines.evaluation import paper
from uam_baselines.evaluation.paper import CONDITIONS, condition, condition_label, parse_condition_label
from uam_baselines.evaluation.runner import Condition
from uam_baselines.learn.seeds import summarize_seeds
from uam_baselines.policies.cards import write_card
from uam_baselines.report import compare, experiments
from uam_baselines.report.experiments import ExperimentPlan, plan_conditions, run_experiments

TINY = ExperimentPlan(
    lambdas=(20,),
    lambda_episodes=4,
    speeds=(50.0,),
    speed_episodes=4,
    routes=(2, 3),
    route_episodes=4,
    blocked_episodes=4,
    baseline_episodes=4,
)
COLS = ["timesteps", "wall_time", "success_rate", "mean_return", "mean_length", "mean_crossing_time"]
COLS += ["invalid_share", "commands_per_aircraft"]


def write_log(path, rows, train_time=True):
    """An evaluations.csv: rows of (timesteps, wall_time, success_rate[, train_time])."""
    path.parent.mkdir(parents=True, exist_ok=True)
    cols = COLS + (["train_time"] if train_time else [])
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            row = dict(zip(COLS, [r[0], r[1], r[2], 10.0, 150.0, r[3] if len(r) > 3 else 50.0, 0.1, 3.0]))
            if train_time:
                row["train_time"] = r[1] - 2.0
            w.writerow(row)
    return path


# -- conditions --------------------------------------------------------------


def test_condition_labels_round_trip():
    cases = [("baseline", None), ("lambda", 10), ("lambda", 7.5), ("speed", 90.0), ("routes", 6), ("blocked", None)]
    cases += [("distribution", "training"), ("distribution", "figure2")]
    for kind, v in cases:
        label = condition_label(kind, v)
        assert parse_condition_label(label) == (kind, v), label
        assert condition(kind, v, seed=7, episodes=3).label == label
    assert [condition_label(*c) for c in cases[:6]] == [
        "baseline",
        "lambda=10",
        "lambda=7.5",
        "speed=90",
        "routes=6",
        "blocked",
    ]
    assert condition_label("distribution", "training") == "training distribution"
    assert set(CONDITIONS) == {"baseline", "lambda", "speed", "routes", "blocked", "distribution"}
    for bad in ("lambda=", "lambda=fast", "routes=2.5", "nothing"):
        with pytest.raises(ValueError):
            parse_condition_label(bad)
    with pytest.raises(ValueError):
        condition_label("blocked", 3)
    with pytest.raises(ValueError):
        condition_label("wind", 3)


def test_plan_conditions_are_the_reports_conditions():
    """The conditions (and so every record and results.json key) are those the report always flew."""
    fig2, train = traffic_preset("figure2"), traffic_preset("training")
    plan = replace(TINY, lambdas=(5, 15), speeds=(30.0,), routes=(4,), seed=11)
    assert plan_conditions(plan) == [
        Condition(train, 11, 4, label="baseline"),
        Condition(replace(fig2, inter_arrival_mean=5.0), 12, 4, label="lambda=5"),
        Condition(replace(fig2, inter_arrival_mean=15.0), 12, 4, label="lambda=15"),
        Condition(fig2, 13, 4, entry_speed=(4, 30.0), label="speed=30"),
        Condition(replace(train, n_routes_choices=(4,)), 14, 4, label="routes=4"),
        Condition(train, 15, 4, blocked="random", label="blocked"),
        Condition(replace(fig2, inter_arrival_mean=10.0), 12, 4, label="lambda=10"),
        Condition(fig2, 12, 4, label="lambda=20"),
    ]
    labels = [c.label for c in plan_conditions(TINY)]
    assert labels == ["baseline", "lambda=20", "speed=50", "routes=2", "routes=3", "blocked", "lambda=10"]
    default = compare.paper.condition("distribution", "training", seed=2023, episodes=9)
    assert default == Condition(seed=2023, episodes=9, label="training distribution")


# -- paper figures -----------------------------------------------------------

PATCHED = {
    "none_success_rate": 0.417,
    "none_crossing_time": 73.0,
    "ppo_success_rate": 0.93,
    "ppo_crossing_time": 47.0,
    "ppo_invalid_share": 0.13,
    "ppo_episode_length": 151.0,
    "optimal_success_rate": 0.98,
    "return_start": -21.0,
    "return_end": 91.0,
    "cv_success_episodes": 7000,
    "cv_crossing_episodes": 3000,
    "fig8_linear": (7, 12),
    "fig8_full_from": 15,
    "fig10_lambdas": (20, 15),
    "fig10_commands": (55, 59),
    "fig10_slow_down_share": (0.09, 0.25),
    "fig10_distance": 800.0,
    "fig11_aircraft_id": 3,
    "fig11_safe_speed": 65.0,
    "fig11_hurts_from": 75.0,
    "routes_range": (2, 7),
    "trained_routes": (2, 4),
    "fig14_slow_down_share": (0.065, 0.17),
    "fig14_commands": (52, 56),
    "blocked_success_rate": 0.31,
    "blocked_episodes": 101,
    "blocked_z": -1.8,
    "blocked_p_value": 0.0361,
}
EXPECTED = [
    "Paper: success quickly passes the no-controller 42 % and converges to ~93-98 %; the mean return rises "
    "from about -21 to about 91; the episode length settles near 151 steps.",
    "Paper: PPO 93 % success, 47 s, ~13 % invalid actions, ~151 steps; no controller ~42 %, 73 s.",
    "stabilises after about 7k episodes, with or without the agent, and that of the crossing time after about "
    "3k; hence 7000 episodes for section 5.1.",
    "roughly linear between lambda = 7 and 12 and reaching 0.98 for lambda >= 15.",
    "(73 s without commands)",
    "| commands / ep, lambda 20 | slow-down share | commands / ep, lambda 15 | slow-down share |",
    "~55 commands per episode with ~9 % slow-downs at lambda = 20; ~59 with ~25 % slow-downs at lambda = 15, "
    "concentrated in the first 800 m.",
    "no loss for entry speeds <= 65 m/s; success falls roughly linearly above (>= 75 m/s hurts).",
    "success drops for 5-7 routes (not trained on) and already from 2 to 4.",
    "most from 2 to 4.",
    "slow-downs are 6.5 % of commands with 2 routes and ~17 % with 4; total commands per episode 52 -> 56.",
    "and the paper's 0.417.",
    "| Z vs 0.417 |",
    "reached 0.31 on 101 episodes against p0 = 0.417, Z = -1.8, p = 0.0361",
    "first evaluation >= 93 %",
    "Paper (one run): PPO 93 % success, 47 s.",
]
ORIGINAL = ["38", "99 %", "46 s", "~11 %", "150", "0.383", "72 s", "6k", "4k", "6000", "lambda = 6 and 11", ">= 14"]
ORIGINAL += ["~54", "~58", "~8 %", "24 %", "900 m", "60 m/s", "70 m/s", "4-6", "7.5 %", "16 %", "53 -> 57", "0.30"]
ORIGINAL += ["0.0446", "-1.7", "lambda = 10", "about -20", "about 90"]


@pytest.fixture(scope="module")
def patched_report(tmp_path_factory):
    """The report (none and FCFS, a tiny plan) with every figure of the paper changed, and
    a training log, a recipe log and a seeds summary."""
    tmp = tmp_path_factory.mktemp("patched")
    log = write_log(tmp / "fast.csv", [(1000, 10.0, 0.5), (2000, 20.0, 0.95)])
    seeds = tmp / "seeds"
    for s, succ in enumerate((0.9, 0.95, 1.0)):
        write_log(seeds / f"seed_{s}" / "evaluations.csv", [(1000, 5.0, 0.2), (2000, 9.0, succ)])
    with pytest.MonkeyPatch.context() as mp:
        for k, v in PATCHED.items():
            mp.setitem(paper.FIGURES, k, replace(paper.FIGURES[k], value=v))
        out = tmp / "report"
        res = run_experiments(
            out,
            ["none", "fcfs"],
            TINY,
            workers=1,
            progress=False,
            training_logs={"my run": log},
            recipe_logs={"fast recipe": log},
            seed_summaries={"Masked PPO": seeds},
        )
        line = compare._paper_line()
        conds = plan_conditions(TINY)
    return out, res, line, conds


def test_every_paper_figure_comes_from_paper_module(patched_report):
    out, res, line, conds = patched_report
    assert set(PATCHED) == set(paper.FIGURES) - {"lambda_range"}  # lambda_range: only ExperimentPlan's default
    text = (out / "report.md").read_text()
    for s in EXPECTED:
        assert s in text, s
    paper_lines = [ln for ln in text.splitlines() if "aper" in ln or "Z vs" in ln]
    for ln in paper_lines:
        for s in ORIGINAL:
            assert s not in ln, (s, ln)
    assert line == (
        "Paper (Santana 2023, section 5.1): PPO 93 % success, 47 s crossing time, ~13 % invalid actions "
        "(commands to inactive aircraft), ~151 steps per episode; no controller ~42 % (0.417), 73 s."
    )
    assert (out / "exp1_actions_lambda15.png").exists() and "lambda=15" in res["summary"]  # Figure 10's rates
    assert next(c for c in conds if c.label == "speed=50").entry_speed == (2, 50.0)  # aircraft ID 3
    assert paper.by_controller()["ppo"]["success_rate"] == 0.99  # restored


def test_unpatched_lines_match_the_thesis():
    assert compare._paper_line() == (
        "Paper (Santana 2023, section 5.1): PPO 99 % success, 46 s crossing time, ~11 % invalid actions "
        "(commands to inactive aircraft), ~150 steps per episode; no controller ~38 % (0.383), 72 s."
    )
    assert ExperimentPlan().lambdas == tuple(range(5, 21)) and ExperimentPlan().routes == (2, 3, 4, 5, 6)
    assert ExperimentPlan().baseline_episodes == 6000
    assert all(f.source for f in paper.FIGURES.values())


# -- the two sections ----------------------------------------------------------


def test_sections_in_the_report(patched_report):
    out, res, _, _ = patched_report
    text = (out / "report.md").read_text()
    assert text.index("## Training curves") < text.index("## Training in minutes") < text.index("## Across training")
    assert "![training speed](training_speed.png)" in text and (out / "training_speed.png").stat().st_size > 0
    assert res["figures"]["training_speed"] == "training_speed.png"
    assert "- fast recipe: first evaluation >= 93 % at 2,000 steps, 18 s (`train_time`; 95.0 %)." in text
    assert "### Masked PPO" in text and "3 seed(s) (0, 1, 2)" in text


def test_training_speed_lines(tmp_path, monkeypatch):
    paper_log = write_log(tmp_path / "p.csv", [(10_000, 100.0, 0.4), (20_000, 200.0, 0.97)], train_time=False)
    fast_log = write_log(tmp_path / "f.csv", [(65_536, 30.0, 0.9), (131_072, 62.5, 0.99), (196_608, 95.0, 1.0)])
    figs = {}
    lines = experiments._training_speed_section(tmp_path, {"paper recipe": paper_log, "fast recipe": fast_log}, figs)
    assert lines[0] == "## Training in minutes"
    assert "- fast recipe: first evaluation >= 99 % at 131,072 steps, 60 s (`train_time`; 99.0 %)." in lines
    assert (
        "- paper recipe: no evaluation reached 99 % in 20,000 steps, 200 s (`wall_time`); best 97.0 % at "
        "20,000 steps, 200 s." in lines
    )
    assert figs == {"training_speed": "training_speed.png"} and (tmp_path / "training_speed.png").exists()
    # default: the shipped recipe logs where they exist, else one line
    missing = {"paper recipe": tmp_path / "none1.csv", "fast recipe": tmp_path / "none2.csv"}
    monkeypatch.setattr(experiments, "RECIPE_LOGS", missing)
    monkeypatch.setattr(experiments, "PRETRAINED", tmp_path / "a" / "b")
    lines = experiments._training_speed_section(tmp_path, None, {})
    assert len([ln for ln in lines if ln]) == 2 and lines[2].startswith("No recipe logs yet: `none1.csv` and")
    monkeypatch.setattr(experiments, "RECIPE_LOGS", {**missing, "fast recipe": fast_log})
    lines = experiments._training_speed_section(tmp_path, None, {})
    assert any(ln.startswith("- fast recipe: first evaluation") for ln in lines)
    assert not any("paper recipe" in ln for ln in lines)


def test_seeds_section_reads_seeds_json(tmp_path):
    """seeds.json as baselines/uam_baselines/learn/seeds.py writes it (nulls for no crossing time); and, without one,
    the seeds' evaluations.csv through uam.metrics.across_seeds."""
    run = tmp_path / "run"
    finals = [(0.9, 52.0), (0.95, 50.0), (1.0, 48.0), (0.0, math.nan)]
    for s, (succ, t) in enumerate(finals):
        write_log(run / f"seed_{s}" / "evaluations.csv", [(1000, 5.0, 0.5, 60.0), (2000, 9.0, succ, t)])
    write_card(run / "seeds.json", summarize_seeds(run, range(4)))
    lines = experiments._seeds_section({"Masked PPO": run / "seeds.json"})
    text = "\n".join(lines)
    st = across_seeds([0.9, 0.95, 1.0, 0.0])
    assert "## Across training seeds" in text and "4 seed(s) (0, 1, 2, 3; 4 not started)" in text
    assert (
        f"| success, last evaluation | 4 | {100 * st['mean']:.1f} % | 0.0-100.0 % | {100 * st['iqm']:.1f} % "
        f"[{100 * st['iqm_ci_low']:.1f}, {100 * st['iqm_ci_high']:.1f}] |" in lines
    )
    ct = across_seeds([52.0, 50.0, 48.0])
    assert (
        f"| crossing time [s], last evaluation | 3 | 50.0 | 48.0-52.0 | {ct['iqm']:.1f} "
        f"[{ct['iqm_ci_low']:.1f}, {ct['iqm_ci_high']:.1f}] |" in lines
    )
    best = across_seeds([0.9, 0.95, 1.0, 0.5])
    assert f"| success, best evaluation | 4 | {100 * best['mean']:.1f} % | 50.0-100.0 % |" in text
    (run / "seeds.json").unlink()  # the folder alone: the same figures from the seeds' logs
    again = experiments._seeds_section({"Masked PPO": run})
    assert [ln for ln in again if ln.startswith("| ")] == [ln for ln in lines if ln.startswith("| ")]
    assert experiments._seeds_section(None) == [] and experiments._seeds_section({}) == []


# -- the command ---------------------------------------------------------------


@pytest.mark.parametrize(
    "args, flag",
    [
        (["--recipe-log", "fast", "nowhere.csv"], "--recipe-log"),
        (["--recipe-log", "fast", "{tmp}/bad.csv"], "--recipe-log"),
        (["--recipe-log", "a", "{tmp}/log.csv", "--recipe-log", "a", "{tmp}/log.csv"], "--recipe-log"),
        (["--seeds-summary", "PPO", "{tmp}/nowhere"], "--seeds-summary"),
        (["--seeds-summary", "PPO", "{tmp}/bad.csv"], "--seeds-summary"),
    ],
)
def test_bad_report_inputs_exit_2(tmp_path, monkeypatch, capsys, args, flag):
    from uam_scripts import experiments as script

    (tmp_path / "bad.csv").write_text("not,a,log\n")
    write_log(tmp_path / "log.csv", [(1000, 1.0, 0.5)])
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        script.main([*(a.replace("{tmp}", str(tmp_path)) for a in args), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and flag in err[0], err
    assert not (tmp_path / "out").exists()


def test_report_inputs_reach_run_experiments(tmp_path, monkeypatch, capsys):
    from uam_scripts import experiments as script

    got = {}
    monkeypatch.setattr(script, "run_experiments", lambda out, ctl, plan, **kw: got.update(kw) or {"seconds": 0})
    log = write_log(tmp_path / "log.csv", [(1000, 1.0, 0.5)])
    write_log(tmp_path / "run" / "seed_0" / "evaluations.csv", [(1000, 1.0, 0.5)])
    script.main(["--out", str(tmp_path / "o"), "--quick", "--no-progress"])
    assert got["recipe_logs"] is None and got["seed_summaries"] == {}  # the shipped recipe logs, no seeds
    args = ["--recipe-log", "fast", str(log), "--recipe-log", "paper", str(log)]
    args += ["--seeds-summary", "Masked PPO", str(tmp_path / "run")]
    script.main(["--out", str(tmp_path / "o"), "--quick", "--no-progress", *args])
    assert got["recipe_logs"] == {"fast": log, "paper": log}
    assert got["seed_summaries"] == {"Masked PPO": tmp_path / "run"}
