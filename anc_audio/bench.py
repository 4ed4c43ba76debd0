"""Benchmarks: how much faster than real time the project's real-time parts run.

Medians of repeated runs in one process, on synthetic drive; run them on one
core (``benchmarks/simulator.py`` sets the BLAS and numba thread counts to 1
before numpy loads) for figures that compare across machines.
"""

import time

import numpy as np


def simulator_realtime_factor(rig, seconds=5.0, repeats=5, blocksize=None, seed=0):
    """Audio seconds simulated per wall second, block by block as the loopback stream runs it.

    Parameters
    ----------
    rig : Rig
        A simulated rig (its scene from the cache).
    seconds : float
        Audio per repeat.
    repeats : int
    blocksize : int, optional
        Default: the rig's.

    Returns
    -------
    dict
        ``median``, ``runs`` (each repeat's factor), ``blocksize``, ``us_per_block``.
    """
    from .backends.simulator import Simulator

    block = blocksize or rig.device.blocksize
    sim = Simulator(rig, max_frames=block)
    rng = np.random.default_rng(seed)
    n_blocks = int(seconds * sim.rate_hz) // block
    drive = (0.05 * rng.standard_normal((n_blocks * block, sim.outputs))).astype(np.float32)
    for i in range(min(n_blocks, 20)):  # warm up: compilation, caches, the history buffer
        sim.process(drive[i * block:(i + 1) * block])
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for i in range(n_blocks):
            sim.process(drive[i * block:(i + 1) * block])
        runs.append(n_blocks * block / sim.rate_hz / (time.perf_counter() - t0))
    median = float(np.median(runs))
    return {"median": median, "runs": runs, "blocksize": block,
            "us_per_block": block / sim.rate_hz / median * 1e6}
