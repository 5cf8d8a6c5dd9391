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
