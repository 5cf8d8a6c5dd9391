"""What the command-line tools share: the trainers' command line (flags derived from the
config dataclasses, :mod:`uam_baselines.flags`), traffic and perturbation options,
output-folder checks, and loading ``--policy`` files up front. Ctrl-C is
:mod:`uam_baselines.signals`.

Every bad value exits with status 2 and one line naming the flag, before any
work starts (argparse's own convention for bad flags).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import tempfile
from collections.abc import Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any

from uam.params import SectorParams, TrafficParams
from uam.scenario import TRAFFIC_PRESETS, traffic_preset
from uam.vehicles import VEHICLE_PRESETS
from uam_baselines.controllers.registry import make_controller, policy_label
from uam_baselines.flags import (
    Parser,
    accel_value,
    add_config_args,
    config_from_args,
    field_default,
    non_negative_int,
    positive_int,
    turn_bank_value,
)
from uam_baselines.learn.seeds import plan

__all__ = [
    "add_traffic_args",
    "traffic_from_args",
    "add_condition_args",
    "condition_from_args",
    "check_out_dir",
    "check_out_file",
    "condition_flags",
    "training_parser",
    "add_seed_args",
    "preload_policies",
]


def training_parser(doc: str, cls: type, argv=None):
    """The trainers' command line: ``--out``, ``--resume``, ``--no-progress``, the
    traffic flags and one flag per field of the config dataclass ``cls``.
    Returns ``(parser, args, config)``; every bad value has exited 2 by then,
    and nothing has been written."""
    p = Parser(doc)
    p.add_argument("--out", required=True, help="run folder: card.json, models, checkpoints/, logs")
    p.add_argument(
        "--resume", action="store_true", help="continue the run in --out from its newest checkpoint that loads"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_traffic_args(p)
    add_config_args(p, cls, skip=("seed",))
    add_seed_args(p, cls)
    recipes = getattr(cls, "RECIPES", None)
    if recipes:
        p.add_argument(
            "--recipe",
            choices=sorted(recipes),
            default=None,
            help="a named set of defaults that other flags override: "
            + "; ".join(
                f"{k} = {', '.join(f'{f}={v}' for f, v in r.items()) or 'the defaults above'}"
                for k, r in recipes.items()
            ),
        )
        pre = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
        pre.add_argument("--recipe")
        known, _ = pre.parse_known_args(argv)
        if known.recipe in recipes:
            p.set_defaults(**recipes[known.recipe])
    # argparse's exclusive group misses "--seed 0 --seeds 1" (a value that *is* the default
    # counts as not given): an unset --seed is told apart by a sentinel instead
    unset = object()
    a = p.parse_args(argv, namespace=argparse.Namespace(seed=unset))
    if a.seed is unset:
        a.seed = field_default(cls.__dataclass_fields__["seed"])
    elif a.seeds is not None:
        p.error("argument --seeds: not allowed with argument --seed")
    out = Path(a.out)
    if a.seeds is not None and len(set(a.seeds)) < len(a.seeds):
        twice = sorted({s for s in a.seeds if a.seeds.count(s) > 1})
        p.error(f"--seeds must be distinct integers >= 0; got {', '.join(map(str, twice))} more than once")
    if a.backend == "ray":
        if importlib.util.find_spec("ray") is None:
            p.error("--backend ray needs Ray: pip install 'uam-merge[ray]'")
    if a.resume and a.seeds is None:
        from uam_baselines.learn.training import checkpoints

        if not checkpoints(out):
            p.error(f"--resume: no checkpoint under {out / 'checkpoints'} (nothing to resume)")
    check_out_dir(p, out, create=False)
    n_aircraft = getattr(a, "n_aircraft", None)
    traffic, _ = traffic_from_args(p, a, **({} if n_aircraft is None else {"n_aircraft": n_aircraft}))
    cfg = config_from_args(p, cls, a, traffic=traffic)
    if a.resume and a.seeds is not None:
        if all(mode == "fresh" for _, _, mode in plan(out, a.seeds, cfg.total_timesteps, resume=True)):
            p.error(
                f"--resume: no checkpoint under {out}/seed_<s>/checkpoints and no finished run "
                f"for any of --seeds {' '.join(map(str, a.seeds))} (nothing to resume)"
            )
    return p, a, cfg


def add_seed_args(p: argparse.ArgumentParser, cls: type) -> None:
    """``--seed`` (the field of the config ``cls``) or ``--seeds`` (one run per seed,
    :mod:`uam_baselines.learn.seeds`), and ``--backend`` (where the runs go)."""
    g = p.add_argument_group("seeds")
    one = g.add_mutually_exclusive_group()
    add_config_args(one, cls, skip=[f.name for f in fields(cls) if f.name != "seed"])
    one.add_argument(
        "--seeds",
        nargs="+",
        type=non_negative_int,
        metavar="SEED",
        help="several runs, one per seed (distinct integers >= 0): seed s trains into OUT/seed_<s>/ as "
        "--seed s --out OUT/seed_<s> would, then OUT/seeds.json summarizes them (IQM with a bootstrap CI)",
    )
    g.add_argument(
        "--backend",
        choices=["local", "ray"],
        default="local",
        help="local: the runs one after another here; ray: one Ray task (1 CPU) per run, on the cluster at "
        "RAY_ADDRESS if set, else on a Ray started here (pip install 'uam-merge[ray]')",
    )


# -- traffic ---------------------------------------------------------------


def add_traffic_args(p: argparse.ArgumentParser) -> None:
    """The traffic options every command shares (evaluation and training)."""
    g = p.add_argument_group("traffic")
    g.add_argument("--preset", default="training", choices=sorted(TRAFFIC_PRESETS), help="traffic distribution")
    g.add_argument("--inter-arrival-mean", type=float, default=None, help="override lambda [s] of the preset")
    g.add_argument(
        "--n-routes", type=int, nargs="+", default=None, help="override the preset's entry-route counts (1..13)"
    )
    g.add_argument(
        "--blocked-share",
        type=float,
        default=None,
        metavar="P",
        help="override the preset's share of episodes with one aircraft ignoring every command (0..1)",
    )


def traffic_from_args(p: argparse.ArgumentParser, a: argparse.Namespace, **fixed: Any) -> tuple[TrafficParams, str]:
    """The :class:`TrafficParams` of the traffic flags (plus ``fixed`` fields) and a label."""

    overrides: dict[str, Any] = dict(fixed)
    label = f"{a.preset} distribution"
    if a.inter_arrival_mean is not None:
        overrides["inter_arrival_mean"] = a.inter_arrival_mean
        overrides["inter_arrival_range"] = None  # a fixed lambda replaces a preset's range
        label += f", lambda = {a.inter_arrival_mean:g} s"
    if a.n_routes is not None:
        n_angles = len(SectorParams().entry_angles)
        bad = [n for n in a.n_routes if not 1 <= n <= n_angles]
        if bad:
            p.error(f"--n-routes must be integers in 1..{n_angles} (the sector's entry routes); got {bad}")
        overrides["n_routes_choices"] = tuple(a.n_routes)
        label += f", {'/'.join(map(str, a.n_routes))} entry routes"
    if getattr(a, "blocked_share", None) is not None:
        overrides["blocked_share"] = a.blocked_share
        label += f", {100 * a.blocked_share:g} % of episodes with a blocked aircraft"
    try:
        traffic = traffic_preset(a.preset, **overrides)
    except ValueError as e:
        msg = str(e).replace("TrafficParams.inter_arrival_mean", "--inter-arrival-mean")
        msg = msg.replace("TrafficParams.blocked_share", "--blocked-share")
        p.error(msg.replace("TrafficParams.n_routes_choices", "--n-routes"))
    return traffic, label


def add_condition_args(p: argparse.ArgumentParser) -> None:
    """Perturbations of the evaluation traffic (the paper's Experiments II and III), for
    commands that fly controllers (not the trainers)."""
    p.add_argument(
        "--accel",
        type=accel_value,
        default=None,
        metavar="A",
        help="speed changes take time: the speed follows a command at most A m/s^2 (SectorParams.accel; "
        "every controller flies it); 'inf' or omitted: the paper's instant change",
    )
    p.add_argument(
        "--vehicles",
        choices=VEHICLE_PRESETS,
        default=None,
        metavar="PRESET",
        help=f"a mixed airspace: vehicle types drawn per aircraft, one of {', '.join(VEHICLE_PRESETS)} "
        "(uam.vehicles: 'bluesky' is the paper's eVTOL, BlueSky's EC35 and C550, as measured in BlueSky); "
        "omitted: the paper's one vehicle",
    )
    p.add_argument(
        "--turn-bank",
        type=turn_bank_value,
        default=None,
        metavar="DEG",
        help="aircraft turn onto the exit route as BlueSky flies it: a fly-by turn at DEG degrees of bank "
        "(SectorParams.turn_bank; BlueSky's default is 25); omitted: the paper's turn on the spot at the merge",
    )
    g = p.add_argument_group("perturbations (the paper's experiments)")
    g.add_argument(
        "--blocked",
        type=positive_int,
        nargs="?",
        const=1,
        default=None,
        metavar="N",
        help="N random aircraft per episode (default 1) ignore every command, the same ones for every "
        "controller (one: the paper's Experiment III)",
    )
    g.add_argument(
        "--entry-speed",
        type=float,
        default=None,
        metavar="V",
        help="aircraft --entry-aircraft enters at V m/s instead of the preset's speed (the paper's Figure 11)",
    )
    g.add_argument(
        "--entry-aircraft",
        type=int,
        default=5,
        metavar="K",
        help="the aircraft ID (1 = first to arrive) --entry-speed applies to (default 5, as in Figure 11)",
    )


def condition_from_args(
    p: argparse.ArgumentParser, a: argparse.Namespace, traffic: TrafficParams, label: str
) -> tuple[dict[str, Any], str]:
    """The ``Condition`` keywords (``accel``, ``vehicles``, ``blocked``, ``entry_speed``) of
    :func:`add_condition_args`'s flags, checked (exit 2 naming the flag), and the label with them."""

    kw: dict[str, Any] = {}
    if getattr(a, "accel", None) is not None:
        kw["accel"] = a.accel
        label += f", accel {a.accel:g} m/s^2"
    if getattr(a, "vehicles", None) is not None:
        kw["vehicles"] = a.vehicles
        label += f", vehicles {a.vehicles}"
    if getattr(a, "turn_bank", None) is not None:
        kw["turn_bank"] = a.turn_bank
        label += f", fly-by turns at {a.turn_bank:g} deg bank"
    if a.blocked is not None:
        n = traffic.n_aircraft
        if a.blocked > n:
            p.error(f"--blocked must be an aircraft count in 1..{n} (aircraft per episode); got {a.blocked}")
        kw["blocked"], kw["n_blocked"] = "random", a.blocked
        label += ", one aircraft blocked" if a.blocked == 1 else f", {a.blocked} aircraft blocked"
    if a.entry_speed is None:
        if a.entry_aircraft != 5:
            p.error("--entry-aircraft needs --entry-speed")
        return kw, label
    s = SectorParams()
    n = traffic.n_aircraft
    if not 1 <= a.entry_aircraft <= n:
        p.error(f"--entry-aircraft must be an aircraft ID in 1..{n} (aircraft per episode); got {a.entry_aircraft}")
    if not (s.v_min <= a.entry_speed <= s.v_max):
        p.error(f"--entry-speed must be in [{s.v_min:g}, {s.v_max:g}] m/s (the speed envelope); got {a.entry_speed:g}")
    kw["entry_speed"] = (a.entry_aircraft - 1, float(a.entry_speed))
    label += f", aircraft {a.entry_aircraft} enters at {a.entry_speed:g} m/s"
    return kw, label


def condition_flags(a: argparse.Namespace) -> list[str]:
    """The traffic and condition flags of ``a`` that differ from their defaults, as a command line
    (what ``uam-demo`` takes to fly an episode of the same condition)."""
    out: list[str] = []
    if a.preset != "training":
        out += ["--preset", a.preset]
    if a.inter_arrival_mean is not None:
        out += ["--inter-arrival-mean", f"{a.inter_arrival_mean:g}"]
    if a.n_routes is not None:
        out += ["--n-routes", *map(str, a.n_routes)]
    if getattr(a, "blocked_share", None) is not None:
        out += ["--blocked-share", f"{a.blocked_share:g}"]
    if getattr(a, "accel", None) is not None:
        out += ["--accel", f"{a.accel:g}"]
    if getattr(a, "vehicles", None) is not None:
        out += ["--vehicles", a.vehicles]
    if getattr(a, "turn_bank", None) is not None:
        out += ["--turn-bank", f"{a.turn_bank:g}"]
    if getattr(a, "blocked", None):  # None (or False): nobody blocked
        out += ["--blocked"] if int(a.blocked) == 1 else ["--blocked", str(int(a.blocked))]
    if getattr(a, "entry_speed", None) is not None:
        out += ["--entry-speed", f"{a.entry_speed:g}", "--entry-aircraft", str(a.entry_aircraft)]
    return out


# -- files -----------------------------------------------------------------


def check_out_dir(p: argparse.ArgumentParser, path: str | Path, flag: str = "--out", create: bool = True) -> Path:
    """Exit 2 unless ``path`` is (or can be made) a writable folder.

    With ``create=False`` nothing is created: the nearest existing parent must be
    a writable folder."""

    out = Path(path)
    if out.exists() and not out.is_dir():
        p.error(f"{flag} must be a folder; {out} is a file")
    probe = out
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        p.error(f"{flag} must be a writable folder; cannot write in {probe}")
    if create:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            p.error(f"{flag} must be a writable folder; {e.strerror}: {out}")
    return out


def check_out_file(p: argparse.ArgumentParser, value: str | Path, flag: str, suffix: str) -> Path:
    """Exit 2 unless ``value`` is a path ending in ``suffix`` (``".gif"``, ``".html"``) in an
    existing, writable folder; nothing is left behind."""
    out = Path(value)
    if out.suffix.lower() != suffix:
        p.error(f"{flag} must be a {suffix} file; got {str(value)!r}")
    if out.is_dir():
        p.error(f"{flag} must be a file; {out} is a folder")
    folder = out.parent
    if not folder.exists():
        p.error(f"{flag} must be in an existing folder; {folder} does not exist")
    if not folder.is_dir():
        p.error(f"{flag} must be in a folder; {folder} is not a folder")
    try:  # os.access is not enough (root, read-only mounts, /proc): try it
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".uam-", suffix=suffix):
            pass
    except OSError as e:
        p.error(f"{flag} must be in a writable folder; cannot write in {folder} ({e.strerror})")
    return out


def preload_policies(p: argparse.ArgumentParser, policies: Sequence[str], labels: Sequence[str]) -> dict[str, str]:
    """Load every ``--policy`` file once here, so a missing, truncated or tampered
    file exits 2 naming it before any work; returns ``{path: label}`` (``--label``
    in order, else the run's name from :func:`uam_baselines.controllers.registry.policy_label`)."""

    if labels and len(labels) != len(policies):
        p.error(f"--label takes one name per --policy ({len(policies)}); got {len(labels)}")
    out = {}
    for i, path in enumerate(policies):
        try:
            make_controller(path)
        except (ValueError, FileNotFoundError, OSError) as e:
            p.error(f"--policy {path}: {e}")
        out[path] = labels[i] if labels else policy_label(path)
    return out
