"""Look-ahead over a portfolio of rules: each step, the rule whose predicted future is clear.

:class:`Lookahead` is a model-predictive controller built on the rules of
:mod:`uam_baselines.controllers.rules`, the way a controller with a trajectory predictor
works: it knows the aircraft now in the sector (what its observation says: positions,
speeds, the speeds it cleared, each aircraft's vehicle type) and the dynamics (the core's:
:meth:`uam.core.BatchSim.load_state` starts a model of the sector from that state), and
it does not know who will enter next. With the ``"compliance"`` blocks in its observation
(the registry's look-aheads read ``"cleared+compliance+type"``), an aircraft it has seen
not follow a command (``followed`` -1, :class:`uam.step.CommandMemory`) ignores every
command in the model too; without them, or before it has seen one, the model assumes
every aircraft follows.

Each step, for each episode:

1. every rule of the portfolio is flown on the model from the current state, with the
   aircraft now in the sector only, until they have all left (or ``horizon`` seconds);
2. of the rules whose flight keeps every pair separated, the one whose aircraft leave
   soonest (the least sum of exit times) gives the step's command; the first rule wins a
   tie;
3. if every rule loses separation: each command the step allows (:func:`uam.core.changes_speed`),
   then the first rule, is flown the same way, and the clear one whose aircraft leave
   soonest is commanded; if none is clear, the command that puts the first loss of
   separation latest.

A flight found clear is remembered, state by state (positions to 0.1 m, speeds, cleared
speeds, types): while the sector is where the model said it would be and its rule is
followed, nothing is flown again; a new aircraft, or a command off the plan, changes the
state and the look-ahead runs again. The portfolio's controllers (rules, or policies
loaded from files) must decide from the observation alone (no memory:
:class:`~uam_baselines.controllers.rules.FCFSBlockage` is refused), each reading blocks
the look-ahead's observation has (``"paper"``, ``"cleared"`` and ``"cleared+type"`` are
parts of ``"cleared+compliance+type"``): each is given those, in its own order.

With one learned policy as the whole portfolio, the look-ahead is a shield: the policy
decides, and a command of the look-ahead's own replaces its command only when the policy's
predicted future loses separation (``counts["all_rules_lose"]`` says how often it looked).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from types import SimpleNamespace
from typing import Any

import numpy as np

from uam.core import BatchSim
from uam.params import SectorParams, check
from uam.step import CommandMemory, action_masks, fold_actions, observation_blocks
from uam_baselines.controllers.rules import FCFSBlockage, Rule, TimeBased

__all__ = ["Lookahead", "policy_observation"]


def policy_observation(controller) -> str:
    """The centralized observation a controller reads: a rule's ``observation``, a policy's
    ``env_kwargs["observation"]`` (``"paper"`` when it has none)."""
    obs = getattr(controller, "observation", None)
    if isinstance(obs, str):
        return obs
    return dict(getattr(controller, "env_kwargs", {}) or {}).get("observation", "paper")


class Lookahead(Rule):
    """Per step, the command of the portfolio rule whose look-ahead keeps every pair
    separated and gets the aircraft out soonest (module doc).

    Args:
        sector: the sector flown (its dynamics are the model's).
        observation: the observation read (every rule of ``policies`` reads it too).
        order: checked as every rule's (:data:`~uam_baselines.controllers.rules.ORDERS`); the
            look-ahead keeps the observation's slots, each controller of the portfolio orders
            them its own way.
        policies: the portfolio, centralized controllers without memory (module doc); the
            first wins a tie.
        horizon: how far ahead the model flies [s] (the aircraft in the sector have usually
            all left before).
        deviations: when every rule loses separation, try each single command first.
    """

    name = "Look-ahead"

    def __init__(
        self,
        sector: SectorParams | None = None,
        observation: str = "cleared+compliance+type",
        order: str = "slot",
        policies: Sequence[Any] = (),
        horizon: float = 150.0,
        deviations: bool = True,
    ):
        super().__init__(sector, observation, order)
        policies = list(policies)
        check(len(policies) >= 1, "Lookahead.policies", "one or more controllers", policies)
        mine = observation_blocks(observation)
        self._blocks = []  # which of the look-ahead's blocks each controller reads, in its order
        self._cols: dict[tuple[int, int], np.ndarray] = {}  # (controller, slots) -> its columns
        for p in policies:
            label = getattr(p, "name", type(p).__name__)
            check(
                getattr(p, "kind", None) == "centralized" and callable(getattr(p, "act", None))
                and not isinstance(p, FCFSBlockage),
                "Lookahead.policies",
                "centralized controllers that decide from the observation alone (not FCFS-blockage: it remembers)",
                label,
            )  # fmt: skip
            theirs = observation_blocks(policy_observation(p))
            check(
                set(theirs) <= set(mine),
                "Lookahead.policies",
                f"controllers whose observation's blocks are among the look-ahead's {observation!r} "
                f"({' + '.join(('paper',) + mine)})",
                f"{label} reads {policy_observation(p)!r}",
            )
            self._blocks.append(np.array([mine.index(b) for b in theirs], dtype=np.int64))
        check(
            self.sector.turn_bank is None,
            "Lookahead.sector.turn_bank",
            "None (the model flies the routes' corners)",
            self.sector.turn_bank,
        )
        check(
            isinstance(horizon, (int, float)) and math.isfinite(horizon) and horizon >= self.sector.dt,
            "Lookahead.horizon",
            f"a number of seconds >= dt = {self.sector.dt}",
            horizon,
        )
        self.policies = policies
        # the time-based variants of the portfolio decide together, one call a step (TimeBased.stacked)
        tbs = [k for k, p in enumerate(policies) if type(p) is TimeBased]
        same = all(
            policies[k].sector == policies[tbs[0]].sector and policies[k].observation == policies[tbs[0]].observation
            and policies[k].order == policies[tbs[0]].order for k in tbs
        )  # fmt: skip
        self._tbs = np.array(tbs if len(tbs) > 1 and same else [], dtype=np.int64)
        self.steps = int(math.ceil(horizon / self.sector.dt))
        self.deviations = bool(deviations)
        self.plans: dict[bytes, int] = {}
        """States found clear, each with the index of the rule whose flight from it is clear."""
        self.counts = {"decisions": 0, "looked_ahead": 0, "all_rules_lose": 0, "saved_by_a_command": 0}
        """What the look-ahead did: decisions, states flown ahead, states where every rule lost
        separation, and of those the ones a single command kept clear."""
        self.chosen = np.zeros(len(policies), dtype=np.int64)
        """How often each rule's flight was chosen when looked ahead."""
        self.decided = np.zeros(len(policies) + 1, dtype=np.int64)
        """Whose command each decision was: each rule's (a flight of it chosen now or remembered),
        and last the look-ahead's own (every rule lost separation)."""

    # -- the model ---------------------------------------------------------
    @staticmethod
    def _keys(active, progress, speed, cleared, angle, sep, blocked) -> list[bytes]:
        m = np.stack([progress, speed, cleared, angle, sep, blocked], axis=-1) * active[..., None]
        m = np.round(m, 1) + 0.0  # + 0.0: -0.0 and 0.0 are the same state
        return [m[r].tobytes() for r in range(m.shape[0])]

    def _theirs(self, obs: np.ndarray, rows: np.ndarray, p: int, n: int) -> np.ndarray:
        """Rows ``rows`` of ``obs`` (the look-ahead's observation, ``n`` slots) as portfolio
        controller ``p`` reads them: the paper's ``3n`` values, then its own blocks."""
        b = self._blocks[p]
        if np.array_equal(b, np.arange(b.size)):  # the start of the look-ahead's
            return obs[rows, : (3 + b.size) * n]
        cols = self._cols.get((p, n))
        if cols is None:  # once per controller and slot count: this runs every step of every flight
            cols = self._cols[p, n] = np.concatenate(
                [np.arange(3 * n), *[np.arange((3 + j) * n, (4 + j) * n) for j in b]]
            )
        return obs[np.ix_(rows, cols)]

    def _decide(self, obs: np.ndarray, masks: np.ndarray, rule: np.ndarray) -> np.ndarray:
        """Actions ``(R,)``: row ``k`` of ``obs`` (the look-ahead's observation) decided by
        portfolio controller ``rule[k]``."""
        n = masks.shape[1] // 2
        out = np.zeros(rule.size, dtype=np.int64)
        stacked = np.isin(rule, self._tbs)
        if stacked.any():
            g = np.flatnonzero(stacked)
            which = np.searchsorted(self._tbs, rule[g])
            tbs = TimeBased.stacked([self.policies[k] for k in self._tbs], which)
            out[g] = tbs.act(self._theirs(obs, g, int(self._tbs[0]), n), masks[g])
        for p in np.unique(rule[~stacked]):
            g = np.flatnonzero(rule == p)
            out[g] = np.asarray(self.policies[p].act(self._theirs(obs, g, int(p), n), masks[g])).reshape(-1)
        return out

    def _fly(self, st: dict[str, np.ndarray], rows: np.ndarray, rule: np.ndarray, first: np.ndarray | None = None):
        """Fly rule ``rule[k]`` from state ``st[rows[k]]`` on the model (the first action
        ``first[k]`` if given). Returns, per flight, the step of its first loss of separation
        (inf: none), the sum of its aircraft's exit times [s] and the states it passed."""
        r = rows.size
        sim = BatchSim(self.sector, st["active"].shape[1], r)
        angle = np.where(st["on_exit"][rows], 0.0, st["angle"][rows])
        sep = st["sep"][rows]
        sim.load_state(
            np.arange(r),
            st["active"][rows],
            angle,
            st["progress"][rows],
            st["speed"][rows],
            st["cleared"][rows],
            st["v_low"][rows],
            st["v_high"][rows],
            st["accel"][rows],
            sep,
            st["blocked"][rows],
        )
        deltas = np.zeros((r, sim.n), dtype=np.int64)
        memory = CommandMemory(r, sim.n)  # no command noted: the observation's own blocks only
        lost = np.full(r, np.inf)
        passed: list[list[bytes]] = [[] for _ in range(r)]
        act = np.zeros(r, dtype=np.int64)
        for h in range(self.steps):
            if h == 0 and first is not None:
                act[:] = first
            else:
                act[:] = self._decide(memory.observe(sim, self.observation), action_masks(sim, self.sector), rule)
            fold_actions(sim, act, deltas)
            sim.step(deltas)
            lost[sim.collision & ~np.isfinite(lost)] = h + 1
            live = np.flatnonzero(~sim.terminated)
            if live.size:
                keys = self._keys(
                    sim.active[live], sim.progress[live], sim.speed[live], sim.cleared[live], angle[live], sep[live],
                    sim.blocked[live],
                )  # fmt: skip
                for k, key in zip(live.tolist(), keys):
                    passed[k].append(key)
            else:
                break
        out = np.where(np.isnan(sim.exited_at), self.steps * self.sector.dt + 100.0, sim.exited_at)
        return lost, np.where(st["active"][rows], out, 0.0).sum(axis=1), passed

    # -- the decision ------------------------------------------------------
    def act(self, obs: np.ndarray, masks: np.ndarray | None = None) -> np.ndarray:
        """Actions ``(B,)`` for observations ``(B, D)`` of the look-ahead's ``observation``
        (``masks``: the valid actions, passed to the portfolio's policies; default from the
        observation). Each controller of the portfolio orders the slots its own way; the
        look-ahead's model keeps the observation's slots."""
        obs = np.atleast_2d(np.asarray(obs))
        st = self.decode(obs)
        b, n = st["active"].shape
        # an aircraft seen not to follow a command (the "compliance" blocks) ignores every command
        # in the model too; without those blocks the model assumes every aircraft follows
        st["blocked"] = st["active"] & (st["followed"] < 0) if "followed" in st else np.zeros((b, n), dtype=bool)
        if masks is None:  # the env's masks (uam.step.action_masks) of the decoded state
            seen = SimpleNamespace(**{k: st[k] for k in ("active", "cleared", "v_low", "v_high")})
            masks = action_masks(seen, self.sector)
        masks = np.atleast_2d(np.asarray(masks, dtype=bool))
        n_rules = len(self.policies)
        if len(self.plans) > 2_000_000:  # forget old plans rather than grow without bound
            self.plans = {}
        rules = np.repeat(np.arange(n_rules), b)
        acts = self._decide(np.tile(obs, (n_rules, 1)), np.tile(masks, (n_rules, 1)), rules).reshape(n_rules, b)
        angle = np.where(st["on_exit"], 0.0, st["angle"])
        keys = self._keys(st["active"], st["progress"], st["speed"], st["cleared"], angle, st["sep"], st["blocked"])
        known = np.array([self.plans.get(k, -1) for k in keys], dtype=np.int64)
        out = acts[np.maximum(known, 0), np.arange(b)]
        self.counts["decisions"] += b
        np.add.at(self.decided, known[known >= 0], 1)
        todo = np.flatnonzero(known < 0)
        if todo.size == 0:
            return out
        self.counts["looked_ahead"] += todo.size
        lost, cost, passed = self._fly(st, np.repeat(todo, n_rules), np.tile(np.arange(n_rules), todo.size))
        lost, cost = lost.reshape(todo.size, n_rules), cost.reshape(todo.size, n_rules)
        stuck = []
        for j, row in enumerate(todo.tolist()):
            clear = np.flatnonzero(~np.isfinite(lost[j]))
            if clear.size:
                p = int(clear[np.argmin(cost[j, clear])])
                self.chosen[p] += 1
                self.decided[p] += 1
                out[row] = acts[p, row]
                self.plans.update(dict.fromkeys(passed[j * n_rules + p], p))
            else:
                stuck.append((row, lost[j].max(), int(np.argmax(lost[j]))))
        if not stuck:
            return out
        self.counts["all_rules_lose"] += len(stuck)
        self.decided[-1] += len(stuck)
        if not self.deviations:
            for row, _, p in stuck:
                out[row] = acts[p, row]
            return out
        # every command the step allows, then the first rule
        cands = [(row, np.flatnonzero(masks[row])) for row, _, _ in stuck]
        rows = np.concatenate([np.full(c.size, row) for row, c in cands])
        first = np.concatenate([c for _, c in cands])
        lost2, cost2, passed2 = self._fly(st, rows, np.zeros(rows.size, dtype=np.int64), first)
        for row, worst, p in stuck:
            k = np.flatnonzero(rows == row)
            clear = k[~np.isfinite(lost2[k])]
            if clear.size:
                q = int(clear[np.argmin(cost2[clear])])
                self.counts["saved_by_a_command"] += 1
                out[row] = first[q]
                self.plans.update(dict.fromkeys(passed2[q][1:], 0))  # after the command: the first rule
            elif lost2[k].max() > worst:
                late = k[lost2[k] == lost2[k].max()]
                out[row] = first[late[np.argmin(cost2[late])]]
            else:
                out[row] = acts[p, row]
        return out
