"""Santana (2023) in one place: the figures its results report, and the conditions they were measured under.

:data:`FIGURES` holds every number of the thesis that ``uam-compare`` and
``uam-experiments`` compare against or quote, each once, with where it is in
the thesis (``/work/shared/paper/santana-2023-thesis.txt``; "section 5.x" is
Part I's results section, "Part III ch. 3" the sample-size appendix). Rates and
shares are fractions, times seconds, lengths steps; the reports format their
prose from these values (:func:`pct`, :func:`num`), so a figure is typed once.

:data:`CONDITIONS` is the one definition of the evaluation conditions of the
results section (and of ``uam-compare``'s default): for each kind its label,
its seed offset and how it is built. :func:`condition` makes the
:class:`~uam_baselines.evaluation.runner.Condition` for ``(kind, value)``,
:func:`condition_label` its label (the keys of ``results.json`` and
``results.csv``), and :func:`parse_condition_label` goes back.
"""

from __future__ import annotations

import string
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from uam.scenario import traffic_preset
from uam_baselines.evaluation.runner import Condition

__all__ = [
    "Figure",
    "FIGURES",
    "value",
    "by_controller",
    "pct",
    "num",
    "ConditionKind",
    "CONDITIONS",
    "condition",
    "condition_label",
    "parse_condition_label",
]


@dataclass(frozen=True)
class Figure:
    """One figure of the thesis."""

    value: Any
    """A number (or a tuple of numbers), in the units of the tables."""
    source: str
    """Where the thesis gives it."""
    what: str = ""


FIGURES: dict[str, Figure] = {
    # -- section 5.1, training metrics (Figures 5-7) -----------------------
    "none_success_rate": Figure(
        0.383,
        "section 5.1 ('about 38%'); the exact 0.383 in section 5.4 (Experiment III's p0, Eq. 29)",
        "success rate without a controller (every action None)",
    ),
    "none_crossing_time": Figure(
        72.0,
        "section 5.1 (1800 m x 2 / 50 m/s = 72 s); section 5.2, the baseline of Figure 9",
        "time to cross the sector per aircraft without commands [s]",
    ),
    "ppo_success_rate": Figure(0.99, "section 5.1 ('about 99%'); abstract", "PPO's success rate"),
    "ppo_crossing_time": Figure(46.0, "section 5.1", "PPO's time to cross the sector per aircraft [s]"),
    "ppo_invalid_share": Figure(
        0.11,
        "section 5.1 ('approximately 11% of the total number of actions')",
        "share of PPO's actions not directed to an active aircraft (the paper's invalid actions)",
    ),
    "ppo_episode_length": Figure(150.0, "section 5.1, Figure 7 ('around 150 steps')", "PPO's episode length [steps]"),
    "optimal_success_rate": Figure(1.0, "section 5.1, Figure 5 (green: the optimal rate)", "the optimal success rate"),
    "return_start": Figure(-20.0, "section 5.1, Figure 6 ('approximately -20')", "mean return early in training"),
    "return_end": Figure(90.0, "section 5.1, Figure 6 ('approximately 90')", "mean return at convergence"),
    "cv_success_episodes": Figure(
        6000,
        "section 5.1; Part III ch. 3, Figure 3.1 ('6k')",
        "episodes after which the CV of the success rate is stable (with or without the agent)",
    ),
    "cv_crossing_episodes": Figure(
        4000,
        "section 5.1; Part III ch. 3 ('4k')",
        "episodes after which the CV of the crossing time is stable",
    ),
    # -- section 5.2, experiment I (Figures 8-11) --------------------------
    "lambda_range": Figure((5, 20), "section 5.2, Figure 8 ('each possible integer value of lambda between 5 and 20')"),
    "fig8_linear": Figure((6, 11), "section 5.2, Figure 8 ('approximately linear between lambda = 6 and 11')"),
    "fig8_full_from": Figure(14, "section 5.2, Figure 8 ('converging to 1 for lambda >= 14')"),
    "fig10_lambdas": Figure((20, 10), "section 5.2, Figure 10 (a) and (b)", "the two arrival rates compared"),
    "fig10_commands": Figure((54, 58), "section 5.2, Figure 10", "commands per episode at lambda = 20 and 10"),
    "fig10_slow_down_share": Figure((0.08, 0.24), "section 5.2, Figure 10", "slow-down share at lambda = 20 and 10"),
    "fig10_distance": Figure(900.0, "section 5.2, Figure 10 ('mainly observed during the first 900m')"),
    "fig11_aircraft_id": Figure(5, "section 5.2, Figure 11", "the aircraft whose entry speed varies"),
    "fig11_safe_speed": Figure(60.0, "section 5.2, Figure 11 ('if v_e <= 60m/s, no problems generalizing')"),
    "fig11_hurts_from": Figure(70.0, "section 5.2, Figure 11 (its first speed above 60 m/s, already lower)"),
    # -- section 5.3, experiment II (Figures 12-14) ------------------------
    "routes_range": Figure((2, 6), "section 5.3, Figure 12", "entry-route counts flown"),
    "trained_routes": Figure((2, 3), "section 5.3, Figure 12 ('not trained on, i.e. 4, 5, and 6 entry routes')"),
    "fig14_slow_down_share": Figure((0.075, 0.16), "section 5.3, Figure 14", "slow-down share with 2 and 3 routes"),
    "fig14_commands": Figure((53, 57), "section 5.3, Figure 14 ('from 53 to 57')", "commands with 2 and 3 routes"),
    # -- section 5.4, experiment III (Eq. 29) ------------------------------
    "blocked_success_rate": Figure(0.30, "section 5.4, Eq. 29", "PPO's success with one aircraft blocked"),
    "blocked_episodes": Figure(100, "section 5.4 ('after sampling for 100 episodes')"),
    "blocked_z": Figure(-1.7, "section 5.4, Eq. 29"),
    "blocked_p_value": Figure(0.0446, "section 5.4"),
}


def value(name: str) -> Any:
    """``FIGURES[name].value`` (read at call time, so a changed figure shows everywhere)."""
    return FIGURES[name].value


def by_controller() -> dict[str, dict[str, float]]:
    """The section 5.1 figures by registry controller, in ``summarize``'s keys (the
    ticks of ``comparison.png``)."""
    return {
        "none": {"success_rate": value("none_success_rate"), "mean_crossing_time": value("none_crossing_time")},
        "ppo": {
            "success_rate": value("ppo_success_rate"),
            "mean_crossing_time": value("ppo_crossing_time"),
            "inactive_share": value("ppo_invalid_share"),
            "mean_length": value("ppo_episode_length"),
        },
    }


def num(x: float) -> str:
    """A figure as the thesis writes it: ``72.0`` -> ``72``, ``0.383`` -> ``0.383``."""
    return f"{round(float(x), 9):g}"


def pct(x: float) -> str:
    """A fraction as a percentage without the sign: ``0.99`` -> ``99``, ``0.075`` -> ``7.5``."""
    return num(100 * float(x))


# -- the conditions ----------------------------------------------------------


@dataclass(frozen=True)
class ConditionKind:
    """One kind of evaluation condition."""

    label: str
    """The label, or its format with one ``{}`` field for the value (``"lambda={:g}"``)."""
    seed_offset: int
    """Added to the base seed: each kind flies its own scenarios."""
    build: Callable[[Any], dict]
    """value -> the :class:`Condition` fields besides seed, episodes and label."""
    value_type: type | None = None
    """The value's type (``None``: the kind takes no value)."""


def _entry_speed(v: float) -> dict:
    return {"traffic": traffic_preset("figure2"), "entry_speed": (value("fig11_aircraft_id") - 1, float(v))}


CONDITIONS: dict[str, ConditionKind] = {
    # section 5.1: the training distribution
    "baseline": ConditionKind("baseline", 0, lambda _: {"traffic": traffic_preset("training")}),
    # section 5.2, Figures 8-10: the Figure 2 sector at arrival rate lambda [s]
    "lambda": ConditionKind(
        "lambda={:g}", 1, lambda v: {"traffic": traffic_preset("figure2", inter_arrival_mean=float(v))}, float
    ),
    # section 5.2, Figure 11: the entry speed [m/s] of one aircraft
    "speed": ConditionKind("speed={:g}", 2, _entry_speed, float),
    # section 5.3, Figures 12-14: k entry routes
    "routes": ConditionKind(
        "routes={:d}", 3, lambda k: {"traffic": traffic_preset("training", n_routes_choices=(int(k),))}, int
    ),
    # section 5.4: one random aircraft ignores every command
    "blocked": ConditionKind("blocked", 4, lambda _: {"traffic": traffic_preset("training"), "blocked": "random"}),
    # uam-compare's default: a named traffic preset as it is
    "distribution": ConditionKind("{} distribution", 0, lambda name: {"traffic": traffic_preset(name)}, str),
}


def _kind(kind: str) -> ConditionKind:
    if kind not in CONDITIONS:
        raise ValueError(f"condition kind must be one of {sorted(CONDITIONS)}; got {kind!r}")
    return CONDITIONS[kind]


def condition_label(kind: str, value: Any = None) -> str:
    """The label of condition ``(kind, value)``: ``("lambda", 10)`` -> ``"lambda=10"``."""
    k = _kind(kind)
    if k.value_type is None:
        if value is not None:
            raise ValueError(f"condition {kind!r} takes no value; got {value!r}")
        return k.label
    return k.label.format(k.value_type(value))


def condition(kind: str, value: Any = None, *, seed: int, episodes: int) -> Condition:
    """The :class:`Condition` ``(kind, value)`` on the scenarios of base seed ``seed``."""
    k = _kind(kind)
    label = condition_label(kind, value)
    return Condition(seed=seed + k.seed_offset, episodes=episodes, label=label, **k.build(value))


def _split(fmt: str) -> tuple[str, str]:
    parts = list(string.Formatter().parse(fmt))
    return parts[0][0], "".join(p[0] for p in parts[1:])


def parse_condition_label(label: str) -> tuple[str, Any]:
    """``(kind, value)`` of a label (``None`` for a kind without value); the inverse of
    :func:`condition_label`. Raises ``ValueError`` for a label no kind makes."""
    for kind, k in CONDITIONS.items():
        if k.value_type is None:
            if label == k.label:
                return kind, None
            continue
        head, tail = _split(k.label)
        if label.startswith(head) and label.endswith(tail) and len(label) > len(head) + len(tail):
            text = label[len(head) : len(label) - len(tail)]
            try:
                v = k.value_type(text)
            except ValueError:
                continue
            if condition_label(kind, v) == label:
                return kind, v
    raise ValueError(f"{label!r} is no condition label ({', '.join(k.label for k in CONDITIONS.values())})")
