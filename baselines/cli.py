"""What the command-line tools share: flags derived from config dataclasses,
traffic options, output-folder checks, and a clean exit on Ctrl-C.

Every bad value exits with status 2 and one line naming the flag, before any
work starts (argparse's own convention for bad flags).
"""

from __future__ import annotations

import argparse
import re
import signal
import sys
from collections.abc import Callable, Sequence
from dataclasses import MISSING, fields
from pathlib import Path
from typing import Any

from uam.params import TrafficParams
from uam.scenario import TRAFFIC_PRESETS, traffic_preset

__all__ = [
    "HelpFormatter",
    "Parser",
    "add_config_args",
    "config_from_args",
    "add_traffic_args",
    "traffic_from_args",
    "check_out_dir",
    "non_negative_int",
    "positive_int",
    "json_object",
    "cli_main",
    "training_parser",
    "add_seed_args",
    "preload_policies",
]


class HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Keeps the module docstring's layout and shows every flag's default."""


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line (status 2), without the usage block."""

    def __init__(self, description: str | None = None, **kw: Any):
        kw.setdefault("formatter_class", HelpFormatter)
        super().__init__(description=description, **kw)

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _int_type(lo: int, what: str) -> Callable[[str], int]:
    def parse(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what}; got {s!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"must be {what}; got {v}")
        return v

    parse.__name__ = what
    return parse


def json_object(s: str) -> dict:
    """A flag value that is a JSON object."""
    import json

    try:
        v = json.loads(s)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"must be a JSON object; {e.msg} in {s!r}") from None
    if not isinstance(v, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object ({{...}}); got {s!r}")
    return v


positive_int = _int_type(1, "an integer >= 1")
non_negative_int = _int_type(0, "an integer >= 0")


def _flag(f) -> str:
    return f.metadata.get("flag", "--" + f.name.replace("_", "-"))


def _default(f) -> Any:
    if f.default is not MISSING:
        return f.default
    if f.default_factory is not MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    return None


def add_config_args(p: argparse.ArgumentParser, cls: type, skip: Sequence[str] = ()) -> None:
    """One flag per field of the dataclass ``cls`` that carries ``metadata["help"]``.

    The flag is ``--field-name`` (or ``metadata["flag"]``), its default the
    field's default, its help the field's help; lists take several values,
    booleans are switches. The values are checked by the dataclass itself in
    :func:`config_from_args`.
    """
    for f in fields(cls):
        if f.name in skip or "help" not in f.metadata:
            continue
        d = _default(f)
        flag = _flag(f)
        kw: dict[str, Any] = {"dest": f.name, "help": f.metadata["help"], "default": d}
        if not isinstance(d, bool):
            kw["metavar"] = flag[2:].upper().replace("-", "_")
        if isinstance(d, bool):
            kw["action"] = argparse.BooleanOptionalAction
        elif isinstance(d, list):
            kw.update(nargs="+", type=type(d[0]) if d else str)
        elif isinstance(d, (int, float, str)):
            kw["type"] = type(d)
        elif "type" in f.metadata:
            kw["type"] = f.metadata["type"]
        if "choices" in f.metadata:
            kw["choices"] = f.metadata["choices"]
        p.add_argument(flag, **kw)


def config_from_args(p: argparse.ArgumentParser, cls: type, a: argparse.Namespace, **extra: Any):
    """Build ``cls`` from the flags of :func:`add_config_args` (and ``extra``); a
    value the dataclass rejects exits 2 with its message, naming the flag."""
    kw = {f.name: getattr(a, f.name) for f in fields(cls) if "help" in f.metadata and hasattr(a, f.name)}
    kw.update(extra)
    try:
        return cls(**kw)
    except ValueError as e:
        msg = str(e)
        for f in fields(cls):
            msg = re.sub(rf"\b\w*Config\.{f.name}\b", _flag(f), msg)
        p.error(msg)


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
        pre = argparse.ArgumentParser(add_help=False)
        pre.add_argument("--recipe")
        known, _ = pre.parse_known_args(argv)
        if known.recipe in recipes:
            p.set_defaults(**recipes[known.recipe])
    # argparse's exclusive group misses "--seed 0 --seeds 1" (a value that *is* the default
    # counts as not given): an unset --seed is told apart by a sentinel instead
    unset = object()
    a = p.parse_args(argv, namespace=argparse.Namespace(seed=unset))
    if a.seed is unset:
        a.seed = _default(cls.__dataclass_fields__["seed"])
    elif a.seeds is not None:
        p.error("argument --seeds: not allowed with argument --seed")
    out = Path(a.out)
    if a.seeds is not None and len(set(a.seeds)) < len(a.seeds):
        twice = sorted({s for s in a.seeds if a.seeds.count(s) > 1})
        p.error(f"--seeds must be distinct integers >= 0; got {', '.join(map(str, twice))} more than once")
    if a.backend == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            p.error("--backend ray needs Ray: pip install 'uam-merge[ray]'")
    if a.resume and a.seeds is None:
        from uam_baselines.common import checkpoints

        if not checkpoints(out):
            p.error(f"--resume: no checkpoint under {out / 'checkpoints'} (nothing to resume)")
    check_out_dir(p, out, create=False)
    n_aircraft = getattr(a, "n_aircraft", None)
    traffic, _ = traffic_from_args(p, a, **({} if n_aircraft is None else {"n_aircraft": n_aircraft}))
    cfg = config_from_args(p, cls, a, traffic=traffic)
    if a.resume and a.seeds is not None:
        from uam_baselines.seeds import plan

        if all(mode == "fresh" for _, _, mode in plan(out, a.seeds, cfg.total_timesteps, resume=True)):
            p.error(
                f"--resume: no checkpoint under {out}/seed_<s>/checkpoints and no finished run "
                f"for any of --seeds {' '.join(map(str, a.seeds))} (nothing to resume)"
            )
    return p, a, cfg


def add_seed_args(p: argparse.ArgumentParser, cls: type) -> None:
    """``--seed`` (the field of the config ``cls``) or ``--seeds`` (one run per seed,
    :mod:`uam_baselines.seeds`), and ``--backend`` (where the runs go)."""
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
    from uam.params import SectorParams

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
    g = p.add_argument_group("perturbations (the paper's experiments)")
    g.add_argument(
        "--blocked",
        action="store_true",
        help="one random aircraft per episode ignores every command, the same one for every controller "
        "(the paper's Experiment III)",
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
    """The ``Condition`` keywords (``blocked``, ``entry_speed``) of :func:`add_condition_args`'s
    flags, checked (exit 2 naming the flag), and the label with them."""
    from uam.params import SectorParams

    kw: dict[str, Any] = {}
    if a.blocked:
        kw["blocked"] = "random"
        label += ", one aircraft blocked"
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


# -- files -----------------------------------------------------------------


def check_out_dir(p: argparse.ArgumentParser, path: str | Path, flag: str = "--out", create: bool = True) -> Path:
    """Exit 2 unless ``path`` is (or can be made) a writable folder.

    With ``create=False`` nothing is created: the nearest existing parent must be
    a writable folder."""
    import os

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


def preload_policies(p: argparse.ArgumentParser, policies: Sequence[str], labels: Sequence[str]) -> dict[str, str]:
    """Load every ``--policy`` file once here, so a missing, truncated or tampered
    file exits 2 naming it before any work; returns ``{path: label}`` (``--label``
    in order, else the run's name from :func:`uam_baselines.zoo.policy_label`)."""
    from uam_baselines.zoo import make_controller, policy_label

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


# -- Ctrl-C ----------------------------------------------------------------


def cli_main(main: Callable[[], Any]) -> Callable[..., Any]:
    """Wrap a CLI's ``main`` so that Ctrl-C (or SIGTERM) ends it with one line and
    the shell's status for that signal (130, 143), never a traceback."""

    def wrapped(*args, **kwargs):
        previous = signal.getsignal(signal.SIGTERM)
        if previous in (signal.SIG_DFL, None):
            signal.signal(signal.SIGTERM, _raise_interrupt)
        try:
            return main(*args, **kwargs)
        except KeyboardInterrupt as e:
            sig = e.args[0] if e.args and isinstance(e.args[0], int) else signal.SIGINT
            print(f"\ninterrupted ({signal.Signals(sig).name}); stopped", file=sys.stderr)
            raise SystemExit(128 + int(sig)) from None

    wrapped.__name__ = main.__name__
    wrapped.__doc__ = main.__doc__
    return wrapped


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(signum)


class SignalScope:
    """While inside ``with``: the first SIGINT/SIGTERM calls :meth:`first` (the work stops
    cleanly), a second raises KeyboardInterrupt at once. Handlers are only installed in the
    main thread, and the previous ones come back on exit."""

    def __init__(self):
        self.signum: int | None = None
        self.old: dict = {}

    def first(self, signum: int) -> None:
        """What the first signal does (subclasses)."""

    def _handle(self, signum, frame):
        if self.signum is not None:
            raise KeyboardInterrupt(signum)
        self.signum = signum
        self.first(signum)

    def __enter__(self):
        import threading

        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self.old[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc):
        for s, h in self.old.items():
            signal.signal(s, h)
        return False
