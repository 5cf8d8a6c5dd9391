"""Many seeds of one training recipe: one after another in this process, or as
Ray tasks on whatever cluster ``ray.init`` reaches.

Seed ``s`` trains into ``OUT/seed_<s>/`` exactly as ``--seed s --out OUT/seed_<s>``
would: the same files and the same numbers, whichever backend runs it and
whatever the other seeds are. ``OUT/seeds.json`` then summarizes the seeds'
evaluations (:func:`summarize_seeds`: per seed the last and the best evaluation,
across seeds mean, min, max and the interquartile mean with a bootstrap
interval, :func:`uam.metrics.across_seeds`), and a table is printed.

Resuming (``resume=True``): a seed whose card says ``"done"`` (at the requested
steps, or stopped at its success threshold) is skipped, one with checkpoints
continues from its newest that loads, any other starts from step 0.

Interrupting: locally, Ctrl-C (or SIGTERM) stops the running seed as it stops a
single run (checkpoint, ``final_model.zip``, card ``"interrupted"``) and no
further seed starts. On Ray the driver asks every running task to do the same
(a second signal cancels them at once, without saving); tasks not started yet
return without training. ``seeds.json`` is written either way, and the command
exits 130 (143).

Files on Ray: a task writes straight into the driver's folder when it sees it
(the same machine, or a file system shared by the nodes; the driver leaves a
probe file with a fresh token in each seed's folder to find out). Otherwise the
task trains in a temporary folder on its node and returns the files, which the
driver writes into ``OUT/seed_<s>/`` (paths in the card are the driver's); to
resume such a seed the driver sends its folder along. Every node needs this
package installed.
"""

from __future__ import annotations

import concurrent.futures
import csv
import json
import math
import os
import signal
import socket
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from uam.metrics import across_seeds

# no torch or SB3 at import: the stop-flag actor's Ray worker imports this module and nothing heavy
from uam_baselines.evaluation.runner import default_workers
from uam_baselines.learn.runs import checkpoints
from uam_baselines.policies.cards import read_card, write_card
from uam_baselines.signals import SignalScope

__all__ = [
    "Job",
    "seed_dir",
    "plan",
    "run_seeds",
    "run_on_ray",
    "summarize_seeds",
    "format_table",
    "train_command",
    "read_evaluations",
    "final_and_best",
    "across_runs",
    "BOOTSTRAP",
]

BOOTSTRAP = {"resamples": 2000, "confidence": 0.95, "seed": 0}
"""The percentile bootstrap of ``seeds.json`` (resampling seeds; reproducible)."""

FIGURES = ("success_rate", "mean_crossing_time")
"""The evaluation columns summarized per seed and across seeds."""

Say = Callable[[str], None]


def say_now(message: str) -> None:
    """Print ``message`` and flush: a run's messages reach a redirected log (``nohup ... > log``)
    when they are said, not when the buffer fills or the run ends."""
    print(message, flush=True)


@dataclass(frozen=True)
class Job:
    """One training run: a recipe (its ``seed`` set), the folder it writes, and whether it resumes."""

    cfg: Any
    out: str
    resume: bool = False
    label: str = "run"


def seed_dir(out: str | Path, seed: int) -> Path:
    return Path(out) / f"seed_{seed}"


def _card(folder: Path) -> dict | None:
    """The run's card, ``None`` if it has none (yet) or it does not read."""
    try:
        return read_card(Path(folder) / "card.json")
    except (OSError, ValueError):
        return None


def plan(out: str | Path, seeds: Sequence[int], total_timesteps: int, resume: bool) -> list[tuple[int, Path, str]]:
    """``(seed, folder, mode)`` for every seed, ``mode`` one of ``"fresh"`` (train from
    step 0), ``"resume"`` (continue from its newest checkpoint) and ``"skip"`` (its
    card says ``"done"`` at ``total_timesteps`` or more, or at its success threshold,
    ``stop_at_success``). Without ``resume`` every
    seed is ``"fresh"``, as a single run without ``--resume``."""
    out_plan = []
    for s in seeds:
        folder = seed_dir(out, s)
        mode = "fresh"
        if resume:
            card = _card(folder) or {}
            reached = int(card.get("timesteps") or 0) >= total_timesteps or card.get("stopped_at_success")
            if card.get("status") == "done" and reached:
                mode = "skip"
            elif checkpoints(folder):
                mode = "resume"
        out_plan.append((s, folder, mode))
    return out_plan


# -- running ---------------------------------------------------------------


def run_seeds(
    train: Callable[..., dict],
    cfg,
    out: str | Path,
    seeds: Sequence[int],
    backend: str = "local",
    resume: bool = False,
    progress_bar: bool = True,
    say: Say = print,
) -> dict:
    """Train ``cfg`` once per seed (``train`` is :func:`uam_baselines.learn.ppo_centralized.train_centralized`
    or :func:`uam_baselines.learn.ppo_decentralized.train_decentralized`), write ``OUT/seeds.json``
    and print its table; returns the summary (``interrupted_by``: the signal that
    stopped the command, or ``None``)."""
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray'; got {backend!r}")
    out = Path(out)
    jobs = []
    for s, folder, mode in plan(out, seeds, cfg.total_timesteps, resume):
        if mode == "skip":
            say(f"seed {s}: done in {folder}/ ({(_card(folder) or {}).get('timesteps')} steps); skipped")
            continue
        if resume and mode == "fresh":
            say(f"seed {s}: no checkpoint under {folder / 'checkpoints'}; training from step 0")
        jobs.append(Job(replace(cfg, seed=s), str(folder), resume=mode == "resume", label=f"seed {s}"))
    out.mkdir(parents=True, exist_ok=True)
    stopped_by: int | None = None
    try:
        if backend == "ray":
            _, stopped_by = run_on_ray(train, jobs, say)
        else:
            for i, job in enumerate(jobs):
                say(f"{job.label} ({i + 1}/{len(jobs)})")
                card = train(job.cfg, job.out, resume=job.resume, progress_bar=progress_bar, say=say)
                if card.get("status") == "interrupted":
                    stopped_by = int(signal.Signals[card["interrupted_by"]])
                    if jobs[i + 1 :]:
                        say(f"not started: {', '.join(j.label for j in jobs[i + 1 :])}")
                    break
    finally:  # also after a second Ctrl-C: record what is there
        summary = summarize_seeds(out, seeds, backend=backend)
        summary["interrupted_by"] = signal.Signals(stopped_by).name if stopped_by else None
        write_card(out / "seeds.json", summary)
        say(format_table(summary))
        say(f"summary: {out / 'seeds.json'}")
    return summary


class _StopFlag:
    """A Ray actor the driver sets on Ctrl-C and the tasks poll."""

    def __init__(self):
        self.signum: int | None = None

    def set(self, signum: int) -> None:
        self.signum = signum

    def get(self) -> int | None:
        return self.signum


class _DriverSignals(SignalScope):
    """While the driver waits: the first SIGINT/SIGTERM is noted in ``signum`` (and relayed
    to the tasks), a second raises KeyboardInterrupt."""


def _init_ray(n_tasks: int) -> bool:
    """Connect to the cluster at ``RAY_ADDRESS``, else start a Ray here (never another
    user's cluster found on this machine); returns whether we started it."""
    import ray

    if ray.is_initialized():
        return False
    address = os.environ.get("RAY_ADDRESS")
    if address:
        ray.init(address=address, log_to_driver=False)
    else:
        n = max(1, min(n_tasks, default_workers()))
        ray.init(address="local", num_cpus=n, include_dashboard=False, log_to_driver=False)
    return True


def run_on_ray(train: Callable[..., dict], jobs: Sequence[Job], say: Say = print) -> tuple[list, int | None]:
    """Each job as a Ray task (``num_cpus=1``); returns the cards (``None`` for a job
    stopped before it started) and the signal that stopped the driver, if any. A
    task's error is raised once every other task has finished."""
    import ray

    if not jobs:
        return [], None
    started = _init_ray(len(jobs))
    token = uuid.uuid4().hex
    probe = f".uam-ray-probe-{token[:12]}"
    made: list[Path] = []
    cards: list[dict | None] = [None] * len(jobs)
    failure: BaseException | None = None
    try:
        flag = ray.remote(num_cpus=0)(_StopFlag).remote()
        task = ray.remote(num_cpus=1, max_retries=0)(_ray_task)
        refs = {}
        for i, job in enumerate(jobs):
            folder = Path(job.out)
            if not folder.exists():
                made.append(folder)
            _write_probe(folder, probe, token)
            sent = [ray.put(_pack(folder)) if job.resume else None]  # nested: fetched only when needed
            refs[task.remote(train, job, os.getcwd(), probe, token, flag, sent)] = i
        cpus = int(ray.cluster_resources().get("CPU", 0))
        say(
            f"{len(jobs)} Ray task(s) ({', '.join(j.label for j in jobs)}) on {cpus} CPU(s); "
            "Ctrl-C asks them to save and stop"
        )
        pending = list(refs)
        with _DriverSignals() as sig:
            relayed = False
            try:
                while pending:
                    if sig.signum is not None and not relayed:
                        ray.get(flag.set.remote(sig.signum))
                        relayed = True
                        say(
                            f"\n{signal.Signals(sig.signum).name}: asking the running tasks to save and stop "
                            "(again to abort without saving)"
                        )
                    done, pending = ray.wait(pending, num_returns=1, timeout=0.5)
                    for ref in done:
                        job = jobs[refs[ref]]
                        try:
                            res = ray.get(ref)
                        except ray.exceptions.RayError as e:
                            failure = failure or e
                            say(f"{job.label}: failed on Ray: {type(e).__name__}")
                            continue
                        cards[refs[ref]] = _collect(job, res, say)
            except KeyboardInterrupt:
                for ref in pending:
                    ray.cancel(ref, force=True)
                raise
        stopped_by = sig.signum
    finally:
        for job in jobs:
            Path(job.out, probe).unlink(missing_ok=True)
        for folder in made:
            if folder.is_dir() and not any(folder.iterdir()):
                folder.rmdir()
        if started:
            ray.shutdown()
    if failure is not None:
        raise failure
    return cards, stopped_by


def _collect(job: Job, res: dict, say: Say) -> dict | None:
    """The driver's side of a finished task: its messages, and its files if it sent them."""
    for line in res["lines"]:
        say(f"[{job.label}] {line.strip()}")
    if res["card"] is None:
        say(f"{job.label}: not started (stopped before)")
        return None
    where = res["node"]
    if res["files"] is not None:
        _unpack(res["files"], Path(job.out))
        where += f", {len(res['files'])} file(s) returned"
    c = res["card"]
    say(f"{job.label}: {c.get('status')} at step {_fmt(c.get('timesteps'), ',')} in {c.get('wall_time_s')} s ({where})")
    return c


def _write_probe(folder: Path, name: str, token: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_text(token)


def _pack(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (probe files aside) as ``{relative path: bytes}``."""
    folder = Path(folder)
    if not folder.is_dir():
        return {}
    return {
        str(p.relative_to(folder)): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and not p.name.startswith(".uam-ray-probe-")
    }


def _unpack(files: dict[str, bytes], folder: Path) -> None:
    """Write ``files`` under ``folder``, each atomically."""
    for rel, data in files.items():
        path = Path(folder) / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_bytes(data)
        os.replace(tmp, path)


def _stop_asked(flag, timeout: float) -> int | None:
    """The driver's stop flag. Read through a future, not ``ray.get``: a task blocked
    in ``ray.get`` lends its CPU to the scheduler, which would start another seed."""
    try:
        return flag.get.remote().future().result(timeout=timeout)
    except concurrent.futures.TimeoutError:
        return None


def _ray_task(train, job: Job, cwd: str, probe: str, token: str, flag, sent: list) -> dict:
    """One job inside a Ray worker (see the module docstring for where files go).

    Ray workers do not receive the terminal's Ctrl-C (SIGINT is blocked in them),
    so a thread polls the driver's stop flag and, once set, calls the handler
    that :func:`uam_baselines.learn.training.run_training` installs while learning: the
    same graceful stop as a signal (a stop asked before learning starts takes
    effect at its first step)."""
    import ray

    lines: list[str] = []
    node = socket.gethostname()
    if _stop_asked(flag, timeout=60) is not None:
        return {"card": None, "lines": lines, "files": None, "node": node}
    finished = threading.Event()
    idle = signal.getsignal(signal.SIGINT)

    def relay_stop() -> None:
        signum = None
        while signum is None:
            if finished.wait(0.5):
                return
            try:
                signum = _stop_asked(flag, timeout=10)
            except Exception:  # the driver is gone: nothing to relay
                return
        while not finished.is_set():
            h = signal.getsignal(signal.SIGINT)
            if h is not idle and callable(h):  # learning: run_training's handler is in place
                h(signum, None)
                return
            finished.wait(0.1)

    threading.Thread(target=relay_stop, daemon=True).start()
    here = os.getcwd()
    try:
        try:
            os.chdir(cwd)  # a relative --out means the same folder as for the driver
            shared = (Path(job.out) / probe).read_text() == token
        except OSError:
            shared = False
        if shared:
            card = train(job.cfg, job.out, resume=job.resume, progress_bar=False, say=lines.append)
            return {"card": card, "lines": lines, "files": None, "node": node}
        with tempfile.TemporaryDirectory(prefix="uam-seed-") as tmp:
            folder = Path(tmp) / "run"
            given = ray.get(sent[0]) if job.resume else {}
            _unpack(given, folder)
            there = str(folder)

            def say(msg: str) -> None:
                lines.append(msg.replace(there, job.out))

            train(job.cfg, there, resume=job.resume, progress_bar=False, say=say)
            card_path = folder / "card.json"
            card_path.write_text(card_path.read_text().replace(there, job.out))  # the driver's paths
            files = {k: v for k, v in _pack(folder).items() if given.get(k) != v}
            card = read_card(card_path)
        return {"card": card, "lines": lines, "files": files, "node": node}
    finally:
        finished.set()
        os.chdir(here)


# -- summary ---------------------------------------------------------------


def read_evaluations(folder: Path) -> list[dict]:
    """``timesteps`` and the :data:`FIGURES` of every row of ``folder``/evaluations.csv
    (``[]`` without one)."""
    try:
        with open(Path(folder) / "evaluations.csv", newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError:
        return []
    return [{"timesteps": int(float(r["timesteps"])), **{k: float(r[k]) for k in FIGURES}} for r in rows]


def final_and_best(rows: Sequence[dict]) -> tuple[dict | None, dict | None]:
    """The last evaluation and the one with the highest success rate (the earliest of equals);
    ``(None, None)`` without evaluations."""
    if not rows:
        return None, None
    return rows[-1], max(rows, key=lambda r: r["success_rate"])  # max keeps the first of equals


def across_runs(runs: Sequence[dict]) -> dict:
    """``<final|best>_<figure>`` -> :func:`uam.metrics.across_seeds` (with :data:`BOOTSTRAP`) over
    the runs that have the figure (each run a dict with ``final`` and ``best``)."""
    stats = {}
    for which in ("final", "best"):
        for k in FIGURES:
            vals = [r[which][k] for r in runs if r[which] is not None]
            stats[f"{which}_{k}"] = across_seeds(vals, **BOOTSTRAP)
    return stats


def summarize_seeds(out: str | Path, seeds: Sequence[int], backend: str = "local") -> dict:
    """The summary of ``OUT/seed_<s>/`` over ``seeds`` (what ``seeds.json`` holds).

    Per seed, from its ``evaluations.csv``: ``final`` is the last evaluation and
    ``best`` the one with the highest success rate (the earliest of equals), each
    with its step, success rate and mean crossing time [s]; ``null`` for a seed
    without evaluations. ``across_seeds[<final|best>_<figure>]`` has ``n``,
    ``mean``, ``min``, ``max``, ``iqm``, ``iqm_ci_low`` and ``iqm_ci_high``
    (:func:`uam.metrics.across_seeds`, with :data:`BOOTSTRAP`) over the seeds
    that have the figure (no crossing time without a successful episode).
    """
    out = Path(out)
    runs = []
    for s in seeds:
        folder = seed_dir(out, s)
        card = _card(folder) or {}
        rows = read_evaluations(folder)
        final, best = final_and_best(rows)
        runs.append(
            {
                "seed": int(s),
                "folder": folder.name,
                "status": card.get("status", "not started"),
                "timesteps": card.get("timesteps"),
                "wall_time_s": card.get("wall_time_s"),
                "interrupted_by": card.get("interrupted_by"),
                "evaluations": len(rows),
                "final": final,
                "best": best,
            }
        )
    stats = across_runs(runs)
    return {
        "seeds": [int(s) for s in seeds],
        "backend": backend,
        "written": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "runs": runs,
        "across_seeds": stats,
        "bootstrap": {**BOOTSTRAP, "method": "percentile bootstrap of the IQM over seeds"},
    }


def _fmt(v, spec: str) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def format_table(summary: dict) -> str:
    """The summary as a short text table (success as a fraction, crossing time in s)."""
    cols = [("final", "success_rate"), ("final", "mean_crossing_time"), ("best", "success_rate")]
    cols.append(("best", "mean_crossing_time"))
    spec = {"success_rate": ".3f", "mean_crossing_time": ".1f"}
    w = 11
    head = f"{'seed':>12} {'status':>11} {'steps':>9} {'final succ':>{w}} {'final t [s]':>{w}} "
    head += f"{'best succ':>{w}} {'(at step)':>{w}} {'best t [s]':>{w}}"
    lines = [head]
    for r in summary["runs"]:
        f, b = r["final"] or {}, r["best"] or {}
        lines.append(
            f"{r['seed']:>12} {r['status']:>11} {_fmt(r['timesteps'], ','):>9} "
            f"{_fmt(f.get('success_rate'), '.3f'):>{w}} {_fmt(f.get('mean_crossing_time'), '.1f'):>{w}} "
            f"{_fmt(b.get('success_rate'), '.3f'):>{w}} {_fmt(b.get('timesteps'), ','):>{w}} "
            f"{_fmt(b.get('mean_crossing_time'), '.1f'):>{w}}"
        )
    st = summary["across_seeds"]

    def row(name: str, get: Callable[[dict, str], str]) -> str:
        cells = [get(st[f"{w}_{k}"], spec[k]) for w, k in cols]
        return f"{name:>12} {'':>11} {'':>9} {cells[0]:>{w}} {cells[1]:>{w}} {cells[2]:>{w}} {'':>{w}} {cells[3]:>{w}}"

    lines.append(row("mean", lambda s, f: _fmt(s["mean"], f)))
    lines.append(row("min", lambda s, f: _fmt(s["min"], f)))
    lines.append(row("max", lambda s, f: _fmt(s["max"], f)))
    lines.append(row("IQM", lambda s, f: _fmt(s["iqm"], f)))
    ci = int(round(100 * BOOTSTRAP["confidence"]))
    lines.append(row(f"IQM {ci} % CI", lambda s, f: f"{_fmt(s['iqm_ci_low'], f)}-{_fmt(s['iqm_ci_high'], f)}"))
    return "\n".join(lines)


# -- the commands ------------------------------------------------------------


def train_command(train: Callable[..., dict], a, cfg, keys: Sequence[str], say: Say = say_now) -> None:
    """What ``uam-train-centralized`` and ``uam-train-decentralized`` do once their
    flags are parsed (:func:`uam_baselines.cli.training_parser`): one run (here, or
    as one Ray task with ``--backend ray``) printing the card's ``keys`` as JSON, or
    one run per ``--seeds`` with ``seeds.json``; exits 128 + signal if a signal
    stopped it."""
    progress = not a.no_progress
    if a.seeds is not None:
        summary = run_seeds(train, cfg, a.out, a.seeds, a.backend, a.resume, progress, say)
        stopped = summary["interrupted_by"]
    else:
        if a.backend == "ray":
            cards, signum = run_on_ray(train, [Job(cfg, a.out, a.resume, label=f"seed {cfg.seed}")], say)
            card = cards[0]
        else:
            card, signum = train(cfg, a.out, resume=a.resume, progress_bar=progress, say=say), None
        if card is not None:
            say(json.dumps({k: card.get(k) for k in keys}))
            if card.get("status") == "interrupted":
                signum = signum or int(signal.Signals[card["interrupted_by"]])
        stopped = signal.Signals(signum).name if signum else None
    if stopped:
        raise SystemExit(128 + signal.Signals[stopped])
