"""experiments writes one report with every figure it promises."""

from uam_baselines.report.experiments import ExperimentPlan, plan_conditions, run_experiments

FIGS = [
    "training_curves.png",
    "cv_curves.png",
    "exp1_lambda.png",
    "exp1_actions_lambda20.png",
    "exp1_actions_lambda10.png",
    "exp1_entry_speed.png",
    "exp2_routes.png",
    "exp2_actions_routes2.png",
    "exp2_actions_routes3.png",
]


def test_experiments_report(tmp_path):
    plan = ExperimentPlan(
        lambdas=(10, 20),
        lambda_episodes=20,
        speeds=(50.0, 90.0),
        speed_episodes=20,
        routes=(2, 3),
        route_episodes=20,
        blocked_episodes=40,
        baseline_episodes=100,
    )
    res = run_experiments(tmp_path, ["none", "fcfs", "masked"], plan, workers=2, progress=False)
    for f in FIGS + ["report.md", "results.csv", "results.json"]:
        assert (tmp_path / f).exists() and (tmp_path / f).stat().st_size > 0, f
    text = (tmp_path / "report.md").read_text()
    for section in ("Figures 5-7", "Figures 8-10", "Figure 11", "Figures 12-14", "Experiment III", "Part III ch. 3"):
        assert section in text, section
    assert "## Training in minutes" in text and "## Across training seeds" not in text  # no seeds given
    s = res["summary"]
    assert list(s) == [c.label for c in plan_conditions(plan)]  # results.json's keys: the registry's labels
    assert s["baseline"]["fcfs"]["episodes"] == 100 and s["blocked"]["none"]["episodes"] == 40
    # blocking changes nothing without commands: the no-controller rate is the unblocked one on the same traffic
    assert 0.0 < s["blocked"]["none"]["success_rate"] < 1.0
