"""Suite-wide setup: numba's kernels compiled once, before the workers start.

In a fresh clone numba has no cache yet (``uam/__pycache__/*.nbi``), and every xdist worker,
and every CLI a test starts before the cache exists, compiles the kernels of :mod:`uam._kernels`
and :mod:`uam.local` itself (about 5 s each). Flying each env a few steps here, in the controlling
process, writes the cache that all of them then load. Without numba this does nothing.
"""

from __future__ import annotations


def _compile_kernels() -> None:
    import numpy as np

    import uam
    from uam import _kernels
    from uam.stream_env import MergeStreamEnv
    from uam.vector import MergeVectorEnv

    if not _kernels.AVAILABLE:
        return
    env = uam.CentralizedMergeEnv()
    env.reset(seed=0)
    for _ in range(5):
        env.step(0)
    par = uam.MergeParallelEnv()
    par.reset(seed=0)
    for _ in range(5):
        if not par.agents:
            break
        par.step({a: 1 for a in par.agents})
    vec = MergeVectorEnv(4)
    vec.reset(seed=0)
    for _ in range(5):
        vec.step(np.zeros(4, dtype=np.int64))
    stream = MergeStreamEnv()
    stream.reset(seed=0)
    for _ in range(5):
        stream.step(0)


def pytest_sessionstart(session) -> None:
    if not hasattr(session.config, "workerinput"):  # the controlling process, not an xdist worker
        _compile_kernels()


# The slowest tests first, so that neither xdist worker is left with a long one at the end while
# the other idles (pytest collects files alphabetically, and test_training's shared runs came last):
# the tests that share a built fixture (an xdist group, run by one worker) and the files whose
# tests start trainers or worker pools. Order only: every test still runs.
SLOW_FIRST = (
    "test_training.py",
    "test_stream_policy.py",
    "test_imitation_cli.py",
    "test_seeds.py",
    "test_compare.py",
    "test_cli.py",
    "test_dynamics_rules.py",
    "test_learning.py",
    "test_packaging.py",
    "test_compare_conditions.py",
    "test_lookahead.py",
)


def _order(item) -> tuple[int, int]:
    grouped = item.get_closest_marker("xdist_group") is not None
    name = item.path.name
    rank = SLOW_FIRST.index(name) if name in SLOW_FIRST else len(SLOW_FIRST)
    return (0 if grouped else 1, rank)


def pytest_collection_modifyitems(session, config, items) -> None:
    items.sort(key=_order)  # stable: the order within a file is kept
