"""Copy a finished training run into baselines/uam_baselines/pretrained/ with its card and evaluation.

    python -m uam_scripts.ship --run runs/ppo_masked --name ppo_masked --episodes 6000

Takes the run's best model (by mean evaluation return, as the paper), evaluates it
deterministically on seeded scenarios of the training distribution, and writes
``<name>.zip``, ``<name>.json`` (recipe, steps, seed, wall time, steps/s,
evaluation) and ``<name>.evaluations.csv`` (the training curve).
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

from uam.metrics import summarize
from uam_baselines.controllers.registry import PRETRAINED
from uam_baselines.evaluation.runner import Condition, run_conditions
from uam_baselines.flags import Parser
from uam_baselines.policies.cards import read_card, write_card
from uam_baselines.report.targets import measure_targets


def main(argv=None) -> None:
    p = Parser(__doc__)
    p.add_argument("--run", required=True, help="training output folder")
    p.add_argument("--name", required=True, help="file stem under baselines/uam_baselines/pretrained/")
    p.add_argument(
        "--model",
        default="best_model",
        help="best_model, final_model, or ckpt_STEPS (the run's checkpoints/ckpt_STEPS_steps.zip: a model chosen on "
        "other episodes than the evaluation's)",
    )
    p.add_argument(
        "--interrupted",
        action="store_true",
        help="ship from a run stopped before the end of its recipe (its card keeps status 'interrupted' and says "
        "how far it got)",
    )
    p.add_argument("--episodes", type=int, default=6000)
    p.add_argument("--seed", type=int, default=2023)
    p.add_argument("--workers", type=int, default=None)
    p.add_argument(
        "--targets",
        action="store_true",
        help="also measure the robust controller's targets (uam_baselines.report.targets) into the card's 'targets'",
    )
    a = p.parse_args(argv)
    run = Path(a.run)
    m = re.fullmatch(r"ckpt_(\d+)", a.model)
    if a.model not in ("best_model", "final_model") and m is None:
        p.error(f"--model must be best_model, final_model or ckpt_STEPS; got {a.model!r}")
    model = f"checkpoints/{a.model}_steps" if m else a.model
    if not (run / f"{model}.zip").is_file():
        p.error(f"--model: {run / f'{model}.zip'} does not exist")
    card = read_card(run / "card.json")
    if card.get("status") != "done" and not (a.interrupted and card.get("status") == "interrupted"):
        raise SystemExit(
            f"{run} has not finished training (card status {card.get('status')!r}; --interrupted ships a stopped run)"
        )
    dst = PRETRAINED / f"{a.name}.zip"
    shutil.copy(run / f"{model}.zip", dst)
    shutil.copy(run / "evaluations.csv", PRETRAINED / f"{a.name}.evaluations.csv")
    card["shipped_model"] = model
    write_card(PRETRAINED / f"{a.name}.json", card)
    # flown under the dynamics it was trained for (the card's env: an acceleration limit, if any) and
    # in its airspace (the recipe's vehicle-type preset, if any)
    accel = card.get("env_kwargs", {}).get("accel")
    vehicles = card.get("recipe", {}).get("vehicles")
    cond = Condition(seed=a.seed, episodes=a.episodes, label="training", accel=accel, vehicles=vehicles)
    (recs,) = run_conditions([str(dst)], [cond], workers=a.workers, desc=a.name)
    s = summarize(recs)
    card["evaluation"] = {
        "episodes": a.episodes,
        "seed": a.seed,
        "deterministic": True,
        "traffic": "training distribution",
        "accel": accel,
        **({"vehicles": vehicles} if vehicles else {}),
        **s,
    }
    write_card(PRETRAINED / f"{a.name}.json", card)
    if a.targets:
        card["targets"] = measure_targets(str(dst), workers=a.workers, progress=True)
        write_card(PRETRAINED / f"{a.name}.json", card)
        for row in card["targets"]:
            print(row["condition"], row["episodes"], f"{100 * row['success_rate']:.2f} %", row["met"])
    print(
        {
            k: s[k]
            for k in (
                "success_rate",
                "success_ci_low",
                "success_ci_high",
                "mean_crossing_time",
                "invalid_share",
                "mean_length",
                "commands_per_aircraft",
            )
        }
    )


if __name__ == "__main__":
    main()
