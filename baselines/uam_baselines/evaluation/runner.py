"""Paired evaluation of many controllers, in parallel over cores or on Ray.

Work is cut into tasks of fixed size (``CHUNK`` episodes of one controller
under one condition). A task names its controller and rebuilds its scenarios
from ``(seed, episode index)``, so any worker, local or on a Ray cluster,
computes exactly the same records: results do not depend on the backend or
the number of workers.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import threading
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from multiprocessing import forkserver

import numpy as np

from uam.params import SectorParams, TrafficParams, check, is_integer
from uam.scenario import Scenario, sample_scenario
from uam.vehicles import VEHICLE_PRESETS, with_vehicles
from uam_baselines.controllers.registry import make_controller
from uam_baselines.evaluation.evaluate import SIMS, evaluate

__all__ = [
    "Condition",
    "scenarios_for",
    "run_conditions",
    "run_task",
    "run_pool",
    "init_worker",
    "CHUNK",
    "CHUNKS",
    "default_workers",
]

CHUNK = 1000
"""Episodes per task (fixed, so batches and hence results never depend on the workers)."""
CHUNKS = {"core": CHUNK, "bluesky": 250}
"""Episodes per task for each simulator (:data:`uam_baselines.evaluation.evaluate.SIMS`): BlueSky
flies a task's episodes as sectors of one simulation, and its tasks are smaller so that 1000
episodes keep several workers busy (fixed too: an episode's BlueSky placement, hence its
record, depends only on its task)."""


@dataclass(frozen=True)
class Condition:
    """One evaluation condition: a traffic distribution and an optional perturbation.

    Attributes:
        traffic: the scenario distribution.
        seed: scenario ``k`` is drawn from ``default_rng([seed, k])``.
        episodes: number of scenarios.
        blocked: ``"random"`` blocks ``n_blocked`` aircraft per episode, drawn uniformly
            (one: the paper's experiment III); ``None`` blocks nobody.
        entry_speed: ``(aircraft index, speed)`` to change one aircraft's entry
            speed (the paper's Figure 11, aircraft ID 5 = index 4).
        label: free text carried into the records.
        accel: the sector's ``SectorParams.accel`` [m/s^2] (None: the paper's instant
            speed changes); every controller flies it, and the rules that plan with the
            dynamics are made for it.
        vehicles: a vehicle-type preset (:data:`uam.vehicles.VEHICLE_PRESETS`) drawn over
            ``traffic`` (:func:`uam.vehicles.with_vehicles`); None: the paper's one vehicle.
        turn_bank: the sector's ``SectorParams.turn_bank`` [deg]: aircraft fly BlueSky's
            bank-limited fly-by turn onto the exit route (None: the paper's turn on the spot).
        sim: the simulator that flies the episodes (:data:`uam_baselines.evaluation.evaluate.SIMS`):
            ``"core"`` (``uam.core``) or ``"bluesky"`` (BlueSky: docs/bluesky.md).
    """

    traffic: TrafficParams = field(default_factory=TrafficParams)
    seed: int = 0
    episodes: int = 1000
    blocked: str | None = None
    entry_speed: tuple[int, float] | None = None
    label: str = ""
    accel: float | None = None
    vehicles: str | None = None
    sim: str = "core"
    turn_bank: float | None = None
    n_blocked: int = 1
    """How many aircraft ``blocked="random"`` blocks (distinct, drawn per episode)."""

    def __post_init__(self) -> None:
        check(isinstance(self.episodes, int) and self.episodes >= 1, "episodes", "an integer >= 1", self.episodes)
        check(self.blocked in (None, "random"), "blocked", "None or 'random'", self.blocked)
        n = self.traffic.n_aircraft
        check(is_integer(self.n_blocked) and 1 <= self.n_blocked <= n, "n_blocked",
              f"an integer in 1..{n} (the aircraft per episode)", self.n_blocked)  # fmt: skip
        _ = self.sector  # a bad accel or turn_bank is refused here, naming the SectorParams field
        check(self.vehicles is None or self.vehicles in VEHICLE_PRESETS, "vehicles",
              f"None or one of {list(VEHICLE_PRESETS)}", self.vehicles)  # fmt: skip
        check(self.sim in SIMS, "sim", f"one of {list(SIMS)}", self.sim)

    @property
    def flown_traffic(self) -> TrafficParams:
        """``traffic`` with the condition's vehicle types (the distribution the scenarios are drawn from)."""
        return with_vehicles(self.traffic, self.vehicles, self.sector)

    @property
    def sector(self) -> SectorParams:
        """The sector flown."""
        return SectorParams(accel=self.accel, turn_bank=self.turn_bank)

    @property
    def env_kwargs(self) -> dict:
        """What every controller's env gets besides its own options: the condition's dynamics (a
        policy trained under another acceleration flies this one, the paper's instant change
        included)."""
        kw: dict = {"accel": self.accel}
        if self.turn_bank is not None:
            kw["turn_bank"] = self.turn_bank
        return kw


def scenarios_for(cond: Condition, start: int = 0, stop: int | None = None) -> list[Scenario]:
    stop = cond.episodes if stop is None else stop
    traffic = cond.flown_traffic
    out = []
    for k in range(start, stop):
        sc = sample_scenario(np.random.default_rng([cond.seed, k]), traffic)
        if cond.blocked == "random":
            rng = np.random.default_rng([cond.seed, k, 1])
            if cond.n_blocked == 1:  # the paper's experiment III, drawn as it always was
                sc = sc.with_blocked(int(rng.integers(sc.n_aircraft)))
            else:
                sc = sc.with_blocked(rng.choice(sc.n_aircraft, size=cond.n_blocked, replace=False).tolist())
        if cond.entry_speed is not None:
            sc = sc.with_entry_speed(int(cond.entry_speed[0]), float(cond.entry_speed[1]))
        out.append(sc)
    return out


_CACHE: dict[tuple[str, SectorParams], object] = {}


def _controller(name: str, sector: SectorParams):
    key = (name, sector)
    ctl = _CACHE.get(key)
    if ctl is None:
        ctl = _CACHE[key] = make_controller(name, sector=sector)
    return ctl


def run_task(task: tuple[str, dict, int, int]) -> list[dict]:
    """Evaluate one controller on episodes ``[start, stop)`` of a condition."""
    name, cond_dict, start, stop = task
    cond_dict = dict(cond_dict)
    cond_dict["traffic"] = TrafficParams(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in cond_dict["traffic"].items()}
    )
    if cond_dict.get("entry_speed") is not None:
        cond_dict["entry_speed"] = tuple(cond_dict["entry_speed"])
    cond = Condition(**cond_dict)
    recs = evaluate(
        _controller(name, cond.sector),
        scenarios_for(cond, start, stop),
        env_kwargs=cond.env_kwargs,
        episode_offset=start,
        sim=cond.sim,
    )
    for r in recs:
        r["controller"] = name
    return recs


def _init_pool_worker() -> None:
    # Ctrl-C reaches the whole process group: the parent stops the pool, workers stay quiet
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    init_worker()


def init_worker() -> None:
    """A worker's torch (if installed) on one thread: small networks run fastest so."""
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def default_workers() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def run_conditions(
    controllers: Sequence[str],
    conditions: Sequence[Condition],
    workers: int | None = None,
    backend: str = "local",
    ray_address: str | None = None,
    progress: bool = True,
    desc: str = "episodes",
) -> list[list[dict]]:
    """Records for every (condition, controller): ``out[c]`` is a list of the
    records of condition ``c`` over all controllers, ``record["controller"]``
    naming each. Every controller flies the same scenarios of a condition."""
    check(backend in ("local", "ray"), "backend", "'local' or 'ray'", backend)
    workers = workers or default_workers()
    check(isinstance(workers, int) and workers >= 1, "workers", "an integer >= 1", workers)
    tasks, owners = [], []
    for ci, cond in enumerate(conditions):
        d = asdict(cond)
        chunk = CHUNKS[cond.sim]
        for name in controllers:
            for s in range(0, cond.episodes, chunk):
                tasks.append((name, d, s, min(s + chunk, cond.episodes)))
                owners.append(ci)
    total = sum(t[3] - t[2] for t in tasks)
    bar = None
    if progress:
        try:
            from tqdm.auto import tqdm
        except ImportError:  # tqdm comes with the train and bluesky extras; without it, no bar
            tqdm = None
        if tqdm is not None:
            bar = tqdm(total=total, desc=desc, unit="ep")
    results: list[list[dict]] = [[] for _ in conditions]

    def collect(i: int, recs: list[dict]) -> None:
        for r in recs:
            r["condition"] = conditions[owners[i]].label
        results[owners[i]].extend(recs)
        if bar is not None:
            bar.update(len(recs))

    try:
        if backend == "ray":
            _run_ray(tasks, collect, workers, ray_address)
        elif workers == 1:
            init_worker()
            for i, t in enumerate(tasks):
                collect(i, run_task(t))
        else:
            run_pool(tasks, collect, workers)
    finally:
        if bar is not None:
            bar.close()
    for recs in results:
        recs.sort(key=lambda r: (controllers.index(r["controller"]), r["episode"]))
    return results


def _indexed_task(item: tuple[int, tuple, Callable]) -> tuple[int, list[dict]]:
    return item[0], item[2](item[1])


def run_pool(tasks, collect: Callable[[int, list], None], workers: int, fn: Callable = run_task) -> None:
    """Tasks over a process pool (``fn(task)`` each, a module-level function; default
    :func:`run_task`); on Ctrl-C (KeyboardInterrupt in the parent) the
    workers are terminated and joined before the interrupt goes on, so no process
    outlives the command."""
    # forkserver: workers start from a clean process, never a fork of one whose
    # torch/OpenMP thread pools are already running (a fork of those can hang)
    ctx = multiprocessing.get_context("forkserver")
    # the server imports the evaluator (numpy, numba's kernels) once and the workers of this and
    # later pools fork from it instead of importing it anew; torch stays out of it (a policy's
    # worker imports it: forking workers from a server holding torch lost Ctrl-C races, a worker
    # outliving its parent). The list is read when the server starts (a process's first pool).
    ctx.set_forkserver_preload([__name__, fn.__module__])
    pool = None
    try:
        with _interrupts_deferred():
            pool = ctx.Pool(processes=min(workers, len(tasks)), initializer=_init_pool_worker)
        for i, recs in pool.imap_unordered(_indexed_task, [(i, t, fn) for i, t in enumerate(tasks)]):
            collect(i, recs)
    except BaseException:
        if pool is not None:
            pool.terminate()
            pool.join()
        raise
    pool.close()
    pool.join()


@contextlib.contextmanager
def _interrupts_deferred():
    """SIGINT held back while a pool starts and delivered when it has (a Ctrl-C in those seconds
    stops the pool that has started): a worker still starting when its parent has gone prints a
    traceback. The forkserver (started here the first time) inherits SIGINT ignored, since it
    imports its preload before it installs its own handlers. Main thread only (elsewhere, as is)."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        handler = signal.signal(signal.SIGINT, signal.SIG_IGN)  # blocked: a Ctrl-C now stays pending
        try:
            forkserver.ensure_running()
        finally:
            signal.signal(signal.SIGINT, handler)
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


def _run_ray(tasks, collect: Callable[[int, list], None], workers: int, address: str | None) -> None:
    try:
        import ray
    except ImportError as e:  # pragma: no cover - depends on the extra
        raise ImportError("--backend ray needs the ray extra: pip install 'uam-merge[ray]'") from e
    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(_ray_task)
        refs = {remote.remote(t): i for i, t in enumerate(tasks)}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                collect(refs[ref], ray.get(ref))
    finally:
        if started:
            ray.shutdown()


def _ray_task(task):
    init_worker()
    return run_task(task)
