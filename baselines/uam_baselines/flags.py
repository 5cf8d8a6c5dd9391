"""Config fields that are also command-line flags, and the argument types of the commands.

A recipe's dataclass declares each field with :func:`config_field` (its help text, and
optionally its flag name, type and choices); :func:`add_config_args` turns the fields into
flags and :func:`config_from_args` builds the dataclass back, so help texts and defaults
have one source. A leaf module (the standard library and ``uam`` only): the recipes
(:mod:`uam_baselines.learn`) and the commands (:mod:`uam_baselines.cli`) both use it.

Every bad value exits with status 2 and one line naming the flag, before any
work starts (argparse's own convention for bad flags).
"""

from __future__ import annotations

import argparse
import json
import re
from collections.abc import Callable, Sequence
from dataclasses import MISSING, field, fields
from typing import Any

__all__ = [
    "HelpFormatter",
    "Parser",
    "config_field",
    "like_field",
    "flag_name",
    "field_default",
    "add_config_args",
    "config_from_args",
    "non_negative_int",
    "positive_int",
    "json_object",
    "accel_value",
    "turn_bank_value",
]


def config_field(default, help: str, **meta):
    """A config field that is also a command-line flag (see :func:`add_config_args`)."""
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: type(default)(default), metadata={"help": help, **meta})
    return field(default=default, metadata={"help": help, **meta})


def like_field(base: type, name: str, default):
    """The field ``name`` of config ``base`` (its help and flag) with another default."""
    return config_field(default, **base.__dataclass_fields__[name].metadata)


class HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Keeps the module docstring's layout and shows every flag's default."""


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line (status 2), without the usage block, and
    that takes every flag only by its full name: an abbreviation is an unrecognized argument
    (argparse would read ``--blocked`` as ``--blocked-share`` where only that flag exists, and
    change its meaning the day a ``--blocked`` is added)."""

    def __init__(self, description: str | None = None, **kw: Any):
        kw.setdefault("formatter_class", HelpFormatter)
        kw.setdefault("allow_abbrev", False)
        super().__init__(description=description, **kw)

    def error(self, message: str):  # type: ignore[override]
        # "argument --sim: expected one argument": say what the flag takes when it has choices
        m = re.match(r"argument (\S+): expected (?:at least )?one argument", message)
        if m:
            for action in self._actions:
                if m.group(1) in action.option_strings and action.choices is not None:
                    message += f" (choose from {', '.join(repr(str(c)) for c in action.choices)})"
                    break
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
    try:
        v = json.loads(s)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"must be a JSON object; {e.msg} in {s!r}") from None
    if not isinstance(v, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object ({{...}}); got {s!r}")
    return v


positive_int = _int_type(1, "an integer >= 1")
non_negative_int = _int_type(0, "an integer >= 0")

ACCEL_HELP = "a number > 0 [m/s^2], or 'inf' for the paper's instant speed changes"


def accel_value(s: str) -> float | None:
    """A ``--accel`` value: a finite number > 0 [m/s^2], or ``inf`` (None: the paper's instant change)."""
    if s.strip().lower() in ("inf", "none", "instant"):
        return None
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {ACCEL_HELP}; got {s!r}") from None
    if v == float("inf"):
        return None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"must be {ACCEL_HELP}; got {s!r}")
    return v


accel_value.__name__ = "accel"

TURN_BANK_HELP = "a bank angle in (0, 90) deg"


def turn_bank_value(s: str) -> float:
    """A ``--turn-bank`` value: a bank angle in (0, 90) deg (``SectorParams.turn_bank``)."""
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {TURN_BANK_HELP}; got {s!r}") from None
    if not 0 < v < 90:
        raise argparse.ArgumentTypeError(f"must be {TURN_BANK_HELP}; got {s!r}")
    return v


turn_bank_value.__name__ = "turn bank"


def flag_name(f) -> str:
    """The flag of a config field: ``--field-name``, or its ``metadata["flag"]``."""
    return f.metadata.get("flag", "--" + f.name.replace("_", "-"))


def field_default(f) -> Any:
    """The default of a dataclass field (``None`` if it has none)."""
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
        d = field_default(f)
        flag = flag_name(f)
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
            msg = re.sub(rf"\b\w*Config\.{f.name}\b", flag_name(f), msg)
        p.error(msg)
