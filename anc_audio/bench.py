"""Benchmarks: how much of one core the real-time parts need (`anc-audio bench`).

Everything runs on one thread (BLAS limited to one with threadpoolctl), on
synthetic data, with medians of repeated runs in one process:

- the controller's per-block work, exactly what the stream callback runs
  (decimation of every input, reference, FELMS, safety, interpolation of
  every output), for a rig's channel counts, control rate, block size, tap
  counts, update block and precision;
- the FELMS alone, and a plain NumPy per-sample FELMS (tensor products per
  sample, the way adaptive-filter code in Python packages runs) on the same
  sizes: their ratio;
- a one-thread matrix product (numpy matmul) as the roofline, in the
  controller's precision;
- the loopback simulator's real-time factor.
"""

import time
from contextlib import contextmanager

import numpy as np

from .control import kernels
from .control.controller import Controller
from .control.felms import PRECISIONS
from .errors import ControlError
from .rig import from_dict

PAPER_RIGS = ("paper-config1", "paper-config2", "paper-config3")


@contextmanager
def one_thread():
    """BLAS on one thread inside the block (numba's kernels are single-threaded already)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        yield


def _median_time(fn, repeats, min_s=0.2):
    """Median seconds per call of `fn`, each repeat running it long enough to be timed."""
    return float(np.median(_interleaved_times([fn], repeats, min_s)[0]))


def _interleaved_times(fns, repeats, min_s=0.2):
    """Seconds per call of each of `fns` in each repeat (a list per function), the functions timed in turn
    within every repeat: on a machine whose speed drifts (shared, throttled) they meet the same moments, and
    the ratio of two of them is taken repeat by repeat."""
    counts = []
    for fn in fns:
        fn()
        t0 = time.perf_counter()
        fn()
        counts.append(max(1, int(min_s / repeats / max(time.perf_counter() - t0, 1e-7))))
    runs = [[] for _ in fns]
    for _ in range(repeats):
        for fn, n, out in zip(fns, counts, runs):
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            out.append((time.perf_counter() - t0) / n)
    return runs


GEMM_N = 1024  # the roofline's square matrix product


def _gemm(precision, n=GEMM_N):
    """A one-thread square matrix product in `precision` (call it inside :func:`one_thread`), and its flops."""
    rng = np.random.default_rng(0)
    a, b = (rng.standard_normal((n, n)).astype(PRECISIONS[precision]) for _ in range(2))
    out = np.empty((n, n), a.dtype)
    return (lambda: np.matmul(a, b, out=out)), 2 * n**3


def gemm_peak_gflops(precision="float32", n=GEMM_N, repeats=5):
    """GFLOP/s of one square matrix product on one thread."""
    gemm, flops = _gemm(precision, n)
    with one_thread():
        s = _median_time(gemm, repeats)
    return flops / s / 1e9


def synthetic_rig(name, inner, outer, actuators, taps, control_rate_hz=1200.0, samplerate_hz=48000,
                  blocksize=256, update=1, precision="float64", path_taps=None):
    """A sound-card rig of the given sizes (reference input, no primary output) for timing."""
    data = {"name": name, "backend": "soundcard",
            "device": {"samplerate_hz": samplerate_hz, "blocksize": blocksize, "inputs": inner + outer + 1,
                       "outputs": actuators},
            "channels": {"inner": [f"1-{inner}"], "outer": [f"{inner + 1}-{inner + outer}"],
                         "reference": inner + outer + 1, "actuators": [f"1-{actuators}"]},
            "control": {"rate_hz": control_rate_hz, "frequency_hz": min(280.0, control_rate_hz / 4),
                        "taps": taps, "path_taps": path_taps or taps, "update": update, "precision": precision,
                        "step": 1e-9}}
    return from_dict(data, f"<bench {name}>")


def synthetic_paths(rig, seed=0):
    """Random lag-first G, H_i, H with the rig's sizes and its path tap count (small: W stays bounded)."""
    ch, L = rig.channels, rig.control.path_taps
    rng = np.random.default_rng(seed)
    n_i, m_o, A = len(ch.inner), len(ch.outer), len(ch.actuators)
    scale = 0.1 / np.sqrt(L)
    return {"G": scale * rng.standard_normal((L, m_o, n_i)), "H_i": scale * rng.standard_normal((L, m_o, A)),
            "H": scale * rng.standard_normal((L, m_o, A))}


def numpy_felms(paths, taps, p, x, alpha=1e-9):
    """A plain NumPy per-sample FELMS: tap-delay lines shifted in place, one tensor product per sum of
    docs/design.md section 6, W (K x A) updated every sample (the form of the adaptive filters in Python
    packages such as pyroomacoustics and padasip). Returns u, e and W."""
    G, H_i, H = paths["G"], paths["H_i"], paths["H"]
    Lg, Mo, Ni = G.shape
    Li, _, A = H_i.shape
    J, K = H.shape[0], taps
    W = np.zeros((K, A))
    ph, uh, eh, xh = np.zeros((Lg, Ni)), np.zeros((Li, A)), np.zeros((J, Mo)), np.zeros(K + J - 1)
    H_rev = np.ascontiguousarray(H[::-1])  # e(n - J + 1 + j) meets H_j: the newest e meets H_{J-1}
    u_out, e_out = np.zeros((len(p), A)), np.zeros((len(p), Mo))
    for n in range(len(p)):
        xh[1:] = xh[:-1]
        xh[0] = x[n]
        ph[1:] = ph[:-1]
        ph[0] = p[n]
        u = xh[:K] @ W
        uh[1:] = uh[:-1]
        uh[0] = u
        e = np.tensordot(G, ph, axes=([0, 2], [0, 1])) + np.tensordot(H_i, uh, axes=([0, 2], [0, 1]))
        eh[1:] = eh[:-1]
        eh[0] = e
        f = np.tensordot(H_rev, eh, axes=([0, 1], [0, 1]))
        W -= alpha * np.outer(xh[J - 1:J - 1 + K], f)
        u_out[n], e_out[n] = u, e
    return u_out, e_out, W


def numpy_felms_us(paths, taps, samples):
    """Microseconds per sample of :func:`numpy_felms` on one thread."""
    rng = np.random.default_rng(1)
    p = rng.standard_normal((samples, paths["G"].shape[2]))
    x = rng.standard_normal(samples)
    with one_thread():
        return _median_time(lambda: numpy_felms(paths, taps, p, x), 3, min_s=0.5) / samples * 1e6


WARM_UP_S = 1.5  # without control before the timing, as a run's --before (at least 1.5 s)


def controller_case(rig, paths=None, repeats=7, numpy_samples=None):
    """Time the controller's per-block work and its FELMS for `rig` (a sound-card or simulated rig).

    Returns
    -------
    dict
        ``name``, sizes, ``us_per_sample`` (the whole per-block work per control sample),
        ``core_fraction`` (of one core, in real time), ``gflops`` (the FELMS's and the front-end's
        operations per second), ``gemm_fraction`` (of the one-thread square matrix product's GFLOP/s in
        the case's precision, ``gemm_peak_gflops``, timed in turn with the block: the median of the
        repeats' ratios), ``felms_us_per_sample``, ``numpy_us_per_sample``, ``numpy_ratio`` (NumPy
        per-sample FELMS over this FELMS), ``products`` (the FELMS's two large products through its packed
        path matrices, "packed", or OpenBLAS, "blas"; see :mod:`anc_audio.dsp.gemm`), and the setup.
    """
    ch, ctl = rig.channels, rig.control
    paths = paths or synthetic_paths(rig)
    block = rig.device.blocksize
    c = Controller(rig, paths, block, record_s=1.0, step=1e-9)
    rng = np.random.default_rng(2)
    n_blocks = 16
    ins = (1e-3 * rng.standard_normal((n_blocks, block, rig.device.inputs))).astype(np.float32)
    out = np.zeros((block, rig.device.outputs), np.float32)
    i = [0]

    def one_block():
        c._call(ins[i[0] % n_blocks], out, 0)
        c.log[:] = 0.0
        c.rec_pos[0] = 0
        i[0] += 1

    # as a run does: the error's level measured without control first (the watchdog's baseline), then
    # control started; the ramp is skipped, so that every timed block does the full work of adapting
    for _ in range(int(np.ceil(WARM_UP_S * rig.device.samplerate_hz / block))):  # the paths' histories filled,
        one_block()  # the smoothed level settled (its time constant is 0.2 s)
    c.start_control()
    c.fs[kernels.GAIN], c.fs[kernels.MODE] = 1.0, kernels.ADAPTING
    w_before = c.W.copy()

    per_sample_rows = block / c.factor
    fe = c.felms
    k = int(round(per_sample_rows))
    p = rng.standard_normal((k, len(ch.inner)))
    x = rng.standard_normal((k, 1))
    u, e = np.zeros((k, len(ch.actuators))), np.zeros((k, len(ch.outer)))

    felms = kernels.entry_point(kernels.felms, p, x, fe.arrays, 1e-12, 1.0, 1, u, e)  # as the block kernel calls it

    def felms_only():
        felms(p, x, fe.arrays, 1e-12, 1.0, 1, u, e)

    gemm, gemm_flops = _gemm(ctl.precision)
    with one_thread():  # the block and the roofline's product in turn: their ratio of the same moments
        block_runs, gemm_runs = _interleaved_times([one_block, gemm], repeats)
        s_felms = _median_time(felms_only, repeats) / k
    check_adapting(c, w_before, rig.name)
    s_block = float(np.median(block_runs))
    frontend = 2 * (len(c.decimator.h) * len(c.in_cols) * per_sample_rows
                    + c.interpolator.history * (len(ch.actuators) + 1) * block)
    flops = fe.flops_per_sample() * per_sample_rows + frontend
    fraction = float(np.median([flops / b / (gemm_flops / g) for b, g in zip(block_runs, gemm_runs)]))
    if numpy_samples is None:
        numpy_samples = max(5, int(2e-2 / max(s_felms * 10, 1e-7)))
    np_us = numpy_felms_us(paths, ctl.taps, numpy_samples)
    return {"name": rig.name, "inner": len(ch.inner), "outer": len(ch.outer), "actuators": len(ch.actuators),
            "taps": ctl.taps, "path_taps": ctl.path_taps, "control_rate_hz": ctl.rate_hz,
            "samplerate_hz": rig.device.samplerate_hz, "blocksize": block, "update": ctl.update,
            "precision": ctl.precision, "us_per_sample": s_block / per_sample_rows * 1e6,
            "core_fraction": s_block / (block / rig.device.samplerate_hz), "gflops": flops / s_block / 1e9,
            "felms_us_per_sample": s_felms * 1e6, "numpy_us_per_sample": np_us,
            "numpy_ratio": np_us / (s_felms * 1e6), "gemm_fraction": fraction,
            "gemm_peak_gflops": float(np.median([gemm_flops / g for g in gemm_runs])) / 1e9, "state_after": c.mode,
            "products": "packed" if fe.packed else "blas"}


def check_adapting(controller, w_before, name):
    """Fail loudly unless every timed block adapted: the state is still "adapting" (diverged, stopped and
    frozen are sticky or counted) and the control filters moved."""
    if controller.mode != "adapting" or np.array_equal(controller.W, w_before):
        why = f" ({controller.reason})" if controller.reason else ""
        raise ControlError(f"bench {name}: the controller was {controller.mode!r}{why} after the timed blocks, "
                           "with its filters " + ("unchanged" if np.array_equal(controller.W, w_before) else
                                                  "moved") + ": the figures would not be those of a controller "
                           "that adapts")


def case_rig(rig, taps=None, update=None, precision=None, blocksize=None):
    """The synthetic rig with `rig`'s sizes and rates, and its block, update and precision unless given;
    `taps` for both the control filters and the paths (default: the rig's own)."""
    ch, ctl = rig.channels, rig.control
    return synthetic_rig(rig.name, len(ch.inner), len(ch.outer), len(ch.actuators), taps or ctl.taps,
                         ctl.rate_hz, rig.device.samplerate_hz, blocksize or rig.device.blocksize,
                         update or ctl.update, precision or ctl.precision, path_taps=taps or ctl.path_taps)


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
    with one_thread():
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


def run(rigs, taps=32, update=None, precision=None, blocksize=None, repeats=7, simulator_rig=None,
        simulator_seconds=5.0, progress=None):
    """`anc-audio bench`: the controller cases of `rigs` (Rig objects) and the simulator's factor.

    Parameters
    ----------
    taps : int or None
        Of the paths and the control filters (None: each rig's own).
    update, precision, blocksize : optional
        Override each rig's ``control.update``, ``control.precision``, ``device.blocksize``.
    simulator_rig : Rig, optional
        Whose simulator to time (None: no simulator figure).
    progress : callable, optional
        ``progress(text)`` before each case.

    Returns
    -------
    dict
        ``gemm_peak_gflops`` (one thread, in the cases' precision: float32 unless every case is float64),
        ``gemm_peak_gflops_by_precision``, ``simulator_realtime_factor`` and ``cases`` (see
        :func:`controller_case`).
    """
    cases = []
    for r in rigs:
        case = case_rig(r, taps, update, precision, blocksize)
        if progress:
            progress(f"{r.name}: {len(case.channels.inner)} inner, {len(case.channels.outer)} outer, "
                     f"{len(case.channels.actuators)} actuators")
        cases.append(controller_case(case, repeats=repeats))
    peaks = {p: gemm_peak_gflops(p) for p in sorted({c["precision"] for c in cases} | {"float32"})}
    main = "float64" if cases and all(c["precision"] == "float64" for c in cases) else "float32"
    out = {"gemm_peak_gflops": peaks[main], "gemm_peak_precision": main, "gemm_peak_gflops_by_precision": peaks,
           "simulator_realtime_factor": None, "cases": cases}
    if simulator_rig is not None:
        if progress:
            progress(f"simulator: {simulator_rig.name}")
        sim = simulator_realtime_factor(simulator_rig, simulator_seconds, repeats=5)
        out["simulator_realtime_factor"] = sim["median"]
        out["simulator"] = {"rig": simulator_rig.name, **sim}
    return out


def sweep(rigs, blocks, simulator_rig=None, progress=None, **kw):
    """`anc-audio bench --blocks`: :func:`run` at each of `blocks` (frames per callback), the simulator once (at
    each rig's own block). Returns :func:`run`'s dict with ``blocks`` and every block's cases (each with its
    ``blocksize``), and ``by_block``: {rig name: [core fraction at each block]}."""
    out = None
    for b in blocks:
        if progress:
            progress(f"blocks of {b} frames")
        res = run(rigs, blocksize=b, simulator_rig=simulator_rig if out is None else None, progress=progress, **kw)
        if out is None:
            out = res
        else:
            out["cases"].extend(res["cases"])
    out["blocks"] = list(blocks)
    out["by_block"] = {r.name: [next(c["core_fraction"] for c in out["cases"] if c["name"] == r.name
                                     and c["blocksize"] == b) for b in blocks] for r in rigs}
    return out

