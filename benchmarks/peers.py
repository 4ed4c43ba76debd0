"""Beside the peers (issue 15.4): this project's FELMS against aspcore, adafilt and padasip, on one thread.

    .venv/bin/python benchmarks/peers.py [--json FILE] [--rounds 3] [--peers-env DIR]

The peers are never dependencies of the package: they are installed on demand into a virtualenv of their
own (default ~/.cache/anc-audio/peers-env: ``python -m venv``, then pip), and their part runs there as a
child process (``--inside-peers check|time``, JSON on stdout), while this project's side runs here. Every
process runs on one thread (OMP_NUM_THREADS, OPENBLAS_NUM_THREADS, MKL_NUM_THREADS, NUMBA_NUM_THREADS = 1;
threadpoolctl's limit around this project's timings).

Every controller runs the same algorithm, the FELMS of docs/design.md section 6 (u = W * x, the estimate
e = G * p + H_i * u, the filtered error f = H^T * e delayed by J - 1, W_k <- W_k - alpha f x(n-J+1-k)):

- this project: :class:`anc_audio.control.felms.Felms`, called as the callback calls it (the compiled entry
  point, 32 control samples per call), the block form with a rig's bundled update block and precision, or
  the per-sample form (update 1, float64);
- aspcore 0.0.5: the estimate and the adjoint through H (time-reversed, transposed) as ``FilterSum``s, W a
  ``BlockLMS`` (its gradient fed the reference delayed by J - 1 and minus the filtered error; it normalises
  its step by the block's reference power);
- adafilt 0.1.0: ``MultiChannelBlockLMS``, a filtered-x block LMS (frequency domain, the gradient
  constrained to K taps, unnormalised), the filtered reference (x through H, per mic and loudspeaker) and
  the estimate made with adafilt's ``FIRFilter``; it converges to the same optimum as the filtered error;
- padasip 1.2.2: one ``FilterLMS`` per loudspeaker, per sample (padasip filters no MIMO signals: the
  estimate and the filtered error are NumPy matrix-vector products per sample, the paths laid out as
  matrices once; its ``adapt(d, x)`` adds mu (d - w.x) x, so it gets d = w.x - f_a).

First the correctness check, in each process before any timing: a small plant (4 mics, G the identity of
one tap so that e = p, H_i = 0, 3 loudspeakers through a path Hp with a bulk delay of one block, 8 taps,
white reference, a disturbance d = P * x), simulated in closed loop block by block (p = d + Hp * u), every
controller adapting from W = 0; its reduction of the residual power over the last third must be within
0.5 dB of the least-squares optimum's (W fitted to d on the filtered references, in NumPy). Then the
timings: us per control sample, the median of --rounds rounds, each round timing calls of 32 control
samples for at least 0.2 s and at least 3 calls (padasip's per-sample form at paper-config1's sizes takes
milliseconds a sample: at least one call, so some tens of samples a round; the table says how many).
Inputs are random (the work per sample does not depend on their values); after each timing the
controller's W must have moved and be finite. Prints a table, writes every figure with --json. Fails
(exit status 1, one line) when a controller misses the optimum, does not adapt, or a peer cannot be
installed or run.
"""

import os

THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")
for _var in THREAD_VARS:
    os.environ[_var] = "1"  # one core: set before numpy and numba load (here and in the child)

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PEERS = {"aspcore": "0.0.5", "adafilt": "0.1.0", "padasip": "1.2.2"}
# what the three need at import time: aspcore's filter and adaptivefilter import scipy, numba, numexpr and (through
# aspcore.utilities) matplotlib; its declared jax, tensorly and samplerate are imported only by modules not used
# here, so aspcore is installed without its dependencies. adafilt and padasip need numpy only.
PEER_DEPS = ("numpy", "scipy", "numba", "numexpr", "matplotlib")
DEFAULT_ENV = Path.home() / ".cache" / "anc-audio" / "peers-env"

CALL = 32  # control samples per timed call: one update block of the bundled rigs, "block 32" of the peers
TAPS = 32  # of the control filters and of the paths, as `anc-audio bench`
MIN_S, MIN_CALLS = 0.2, 3  # each round: at least this long and this many calls
TIMING_STEP = 1e-9  # small: W moves but stays bounded over the timed calls
# the plant of the correctness check
PLANT = {"mics": 4, "actuators": 3, "taps": 8, "block": 8, "path_taps": 6, "samples": 60000, "seed": 7}
CHECK_STEP = 0.005  # the step of every controller on the plant, times 1 / lambda_max of the filtered references
TOLERANCE_DB = 0.5


# -- shared by both processes (NumPy only) ---------------------------------------------------------------------


def make_plant(mics, actuators, taps, block, path_taps, samples, seed):
    """The small plant: Hp (J, mics, actuators) with a bulk delay of one block (so that a block's p depends on
    earlier blocks' drives only), a white reference x and the disturbance d = P * x at the mics, P the
    response of Hp to a random K-tap controller plus a random FIR that no K-tap controller cancels."""
    rng = np.random.default_rng(seed)
    Hp = np.zeros((block + path_taps, mics, actuators))
    Hp[block:] = 0.3 * rng.standard_normal((path_taps, mics, actuators))
    x = rng.standard_normal(samples)
    w_true = 0.5 * rng.standard_normal((taps, actuators))
    extra = 0.12 * rng.standard_normal((Hp.shape[0] + taps, mics))
    d = -np.einsum("nmka,ka->nm", regressors(Hp, x, taps), w_true)
    d += np.stack([np.convolve(x, extra[:, m])[:samples] for m in range(mics)], axis=1)
    return {"Hp": Hp, "x": x, "d": d, "taps": taps, "block": block}


def regressors(Hp, x, taps):
    """Phi (n, mics, taps, actuators): x filtered through Hp from each loudspeaker to each mic, delayed by k."""
    n = len(x)
    _, M, A = Hp.shape
    r = np.stack([np.stack([np.convolve(x, Hp[:, m, a])[:n] for a in range(A)], -1) for m in range(M)], 1)
    phi = np.zeros((n, M, taps, A))
    for k in range(taps):
        phi[k:, :, k, :] = r[:n - k]
    return phi


def window(plant):
    """The samples over which the residual is compared: the last third."""
    n = len(plant["x"])
    return slice(n - n // 3, n)


def optimum(plant):
    """The least-squares optimum over the compared window: its reduction (dB), W and lambda_max (the largest
    eigenvalue of the filtered references' autocorrelation, which sets every controller's step)."""
    w = window(plant)
    d = plant["d"][w]
    phi = regressors(plant["Hp"], plant["x"], int(plant["taps"]))[w]
    K, A = phi.shape[2:]
    Phi = phi.reshape(-1, K * A)
    W = np.linalg.lstsq(Phi, -d.ravel(), rcond=None)[0]
    res = d.ravel() + Phi @ W
    lam = float(np.linalg.eigvalsh(Phi.T @ Phi / len(d))[-1])
    return {"reduction_db": float(10 * np.log10(np.sum(d**2) / np.sum(res**2))), "W": W.reshape(K, A),
            "lambda_max": lam}


def plant_paths(plant):
    """The controllers' paths for the plant: G the identity of one tap, H_i = 0, H = Hp (so e = p)."""
    Hp = plant["Hp"]
    M, A = Hp.shape[1:]
    return {"G": np.eye(M)[None], "H_i": np.zeros((1, M, A)), "H": Hp}


def closed_loop(plant, ctl):
    """Run `ctl` (``block(p, x) -> u``) on the plant block by block, p = d + Hp * u; returns the reduction
    (dB) of the residual power over the compared window, and p."""
    x, d, Hp, B = plant["x"], plant["d"], plant["Hp"], int(plant["block"])
    n = len(x)
    J, _, A = Hp.shape
    delay = int(np.flatnonzero(np.abs(Hp).reshape(J, -1).sum(1))[0])
    if delay < B or n % B:
        raise SystemExit(f"the plant's bulk delay {delay} is shorter than its block {B}, or {n} samples are not "
                         "whole blocks")
    u = np.zeros((J + n, A))  # J samples of silence first
    p = np.empty_like(d)
    for s in range(0, n, B):
        pb = d[s:s + B].copy()
        for j in range(delay, J):  # only earlier blocks' drives
            pb += u[J + s - j:J + s - j + B] @ Hp[j].T
        p[s:s + B] = pb
        u[J + s:J + s + B] = ctl.block(pb, x[s:s + B])
    if not np.all(np.isfinite(p)):
        raise SystemExit(f"{ctl.name}: diverged on the plant (a non-finite residual)")
    w = window(plant)
    return float(10 * np.log10(np.sum(d[w] ** 2) / np.sum(p[w] ** 2))), p


def check_row(name, reached, best, W):
    """One row of the correctness table; `W` (K, A) as reached, beside the optimum's."""
    return {"controller": name, "reduction_db": reached, "optimum_db": best["reduction_db"],
            "difference_db": reached - best["reduction_db"],
            "w_relative_error": float(np.linalg.norm(W - best["W"]) / np.linalg.norm(best["W"])),
            "within": bool(abs(reached - best["reduction_db"]) <= TOLERANCE_DB)}


def time_calls(ctl, inputs, rounds, min_s=MIN_S, min_calls=MIN_CALLS):
    """us per control sample of ``ctl.block`` over `inputs` (a list of (p, x) of CALL samples, cycled): one call
    to warm up (compilation), one to size the rounds, then `rounds` rounds of at least `min_s` and `min_calls`
    calls; the median, each round's figure, and the calls per round. Afterwards W must have moved and be
    finite."""
    w0 = ctl.W.copy()
    i = 0

    def call():
        nonlocal i
        p, x = inputs[i % len(inputs)]
        ctl.block(p, x)
        i += 1

    call()
    t0 = time.perf_counter()
    call()
    once = max(time.perf_counter() - t0, 1e-7)
    n = max(min_calls, int(np.ceil(min_s / once)))
    samples = len(inputs[0][0])
    runs = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(n):
            call()
        runs.append((time.perf_counter() - t0) / (n * samples) * 1e6)
    W = ctl.W
    if not np.all(np.isfinite(W)) or np.array_equal(W, w0):
        raise SystemExit(f"{ctl.name}: its W is {'not finite' if not np.all(np.isfinite(W)) else 'unchanged'} "
                         "after the timed calls: the figures would not be those of a controller that adapts")
    return {"us_per_sample": float(np.median(runs)), "rounds_us": runs, "calls_per_round": n,
            "samples_per_call": samples}


def random_inputs(inner, calls=8, samples=CALL, seed=2):
    """Random p (samples x inner) and x (samples) for the timed calls."""
    rng = np.random.default_rng(seed)
    return [(rng.standard_normal((samples, inner)), rng.standard_normal(samples)) for _ in range(calls)]


# -- the peers (only in the peers' env) ----------------------------------------------------------------------------


class AspcoreFelms:
    """The FELMS of aspcore's parts: ``FilterSum`` for G * p, H_i * u and the adjoint through H, ``BlockLMS``
    for W (its gradient sum_n error(n) ref(n - k) fed ref = x delayed by J - 1 and error = -f; its step is
    mu / (the block's reference power + regularisation))."""

    def __init__(self, paths, taps, block, step, regularization=1e-3):
        from aspcore.adaptivefilter import BlockLMS
        from aspcore.filter import FilterSum

        G, H_i, H = paths["G"], paths["H_i"], paths["H"]
        A, J = H.shape[2], H.shape[0]
        self.name = f"aspcore {PEERS['aspcore']} FilterSum + BlockLMS"
        self.g = FilterSum(np.ascontiguousarray(G.transpose(2, 1, 0)))  # (N_i, M_o, L)
        self.hi = FilterSum(np.ascontiguousarray(H_i.transpose(2, 1, 0)))  # (A, M_o, L)
        self.adj = FilterSum(np.ascontiguousarray(H[::-1].transpose(1, 2, 0)))  # tap l: H_{J-1-l}^T, (M_o, A, J)
        self.lms = BlockLMS(taps, 1, A, step, regularization)
        self.xd = np.zeros((1, J - 1))  # the reference's last J - 1 samples
        self.block_len = block

    def block(self, p, x):
        xr = np.ascontiguousarray(x, float)[None, :]
        u = self.lms.process(xr)  # (A, B), W of this block
        e = self.g.process(np.ascontiguousarray(p.T)) + self.hi.process(u)
        f = self.adj.process(e)  # f(n) = sum_j H_j^T e(n - J + 1 + j)
        xcat = np.concatenate((self.xd, xr), axis=1)
        ref, self.xd = xcat[:, :xr.shape[1]], xcat[:, xr.shape[1]:]  # x(n - J + 1)
        self.lms.update(np.ascontiguousarray(ref), -f)
        return u.T

    @property
    def W(self):
        return self.lms.filt.ir[0].T.copy()  # (K, A)


class AdafiltFxlms:
    """adafilt's ``MultiChannelBlockLMS`` (filtered x: the reference through H from each loudspeaker to each
    mic, made with ``FIRFilter``), the estimate G * p + H_i * u with ``FIRFilter``s. Its update adds
    stepsize * X^* E with e = G p + H_i u: a negative stepsize (verified by the correctness check)."""

    def __init__(self, paths, taps, block, step, normalized=False):
        from adafilt import FIRFilter, MultiChannelBlockLMS

        G, H_i, H = paths["G"], paths["H_i"], paths["H"]
        M, A = H.shape[1:]
        self.name = f"adafilt {PEERS['adafilt']} MultiChannelBlockLMS"
        self.g = FIRFilter(G, subscripts="nmi,ni->nm")
        self.hi = FIRFilter(H_i, subscripts="nma,na->nm")
        self.hx = FIRFilter(H[:, :, :, None], subscripts="nmak,nk->nmak")  # (B, M_o, A, 1)
        self.lms = MultiChannelBlockLMS(Nout=A, Nin=1, Nsens=M, length=taps, blocklength=block, stepsize=-step,
                                        normalized=normalized, constrained=True)

    def block(self, p, x):
        xr = np.asarray(x, float)[:, None]
        u = self.lms.filt(xr)  # (B, A)
        e = self.g(p) + self.hi(u)
        self.lms.adapt(self.hx(xr), e)
        return u

    @property
    def W(self):
        return self.lms.w[:, :, 0].copy()  # (K, A)


class PadasipFelms:
    """One padasip ``FilterLMS`` per loudspeaker, per sample: u_a = w_a . x(n..n-K+1); the estimate and the
    filtered error as NumPy matrix-vector products (the paths laid out as matrices once); then each filter's
    ``adapt(w_a . xd - f_a, xd)``, xd = x(n-J+1..n-J-K+2), which adds -mu f_a xd."""

    def __init__(self, paths, taps, step):
        from padasip.filters import FilterLMS

        G, H_i, H = paths["G"], paths["H_i"], paths["H"]
        Lg, M, Ni = G.shape
        Li, _, A = H_i.shape
        J = H.shape[0]
        self.name = f"padasip {PEERS['padasip']} FilterLMS per loudspeaker"
        self.K, self.J = taps, J
        self.filters = [FilterLMS(n=taps, mu=step, w="zeros") for _ in range(A)]
        self.Gm = np.ascontiguousarray(G.transpose(1, 0, 2).reshape(M, Lg * Ni))  # newest lag first
        self.Him = np.ascontiguousarray(H_i.transpose(1, 0, 2).reshape(M, Li * A))
        self.Hadj = np.ascontiguousarray(H[::-1].transpose(2, 0, 1).reshape(A, J * M))  # newest e meets H_{J-1}
        self.ph, self.uh, self.eh = np.zeros((Lg, Ni)), np.zeros((Li, A)), np.zeros((J, M))
        self.xh = np.zeros(taps + J - 1)

    def block(self, p, x):
        K, J = self.K, self.J
        ph, uh, eh, xh = self.ph, self.uh, self.eh, self.xh
        out = np.zeros((len(p), len(self.filters)))
        for n in range(len(p)):
            xh[1:] = xh[:-1]
            xh[0] = x[n]
            ph[1:] = ph[:-1]
            ph[0] = p[n]
            xv = xh[:K]
            u = np.array([f.predict(xv) for f in self.filters])
            uh[1:] = uh[:-1]
            uh[0] = u
            eh[1:] = eh[:-1]
            eh[0] = self.Gm @ ph.ravel() + self.Him @ uh.ravel()
            fv = self.Hadj @ eh.ravel()
            xd = xh[J - 1:J - 1 + K].copy()
            for a, f in enumerate(self.filters):
                f.adapt(f.predict(xd) - fv[a], xd)
            out[n] = u
        return out

    @property
    def W(self):
        return np.stack([f.w for f in self.filters], axis=1)  # (K, A)


def peer_versions():
    from importlib.metadata import version

    return {name: version(name) for name in (*PEERS, *PEER_DEPS)}


def inside_check(data):
    """The peers on the plant (in the peers' env): one row per peer, as this project's."""
    plant = dict(np.load(data / "plant.npz"))
    best = optimum(plant)
    alpha = CHECK_STEP / best["lambda_max"]
    K, B = int(plant["taps"]), int(plant["block"])
    paths = plant_paths(plant)
    ctls = [(AspcoreFelms(paths, K, B, alpha * B * np.mean(plant["x"] ** 2)), f"block {B}, float64"),
            (AdafiltFxlms(paths, K, B, alpha), f"block {B}, float64, unnormalised"),
            (PadasipFelms(paths, K, alpha), "per sample, float64")]
    rows = []
    for ctl, how in ctls:
        reached, _ = closed_loop(plant, ctl)
        rows.append(check_row(f"{ctl.name}, {how}", reached, best, ctl.W))
        print(f"  {rows[-1]['controller']}: {reached:.2f} dB (optimum {best['reduction_db']:.2f})", file=sys.stderr,
              flush=True)
    return {"rows": rows, "versions": peer_versions(), "python": platform.python_version()}


def inside_time(data, rounds):
    """The peers' timings (in the peers' env) of the cases in data/cases.json."""
    spec = json.loads((data / "cases.json").read_text())
    arrays = np.load(data / "paths.npz")
    out = []
    for case in spec:
        paths = {k: arrays[f"{case['paths']}_{k}"] for k in ("G", "H_i", "H")}
        inputs = random_inputs(paths["G"].shape[2])
        if case["form"] == "block":
            peers = [AspcoreFelms(paths, TAPS, CALL, 1e-6), AdafiltFxlms(paths, TAPS, CALL, TIMING_STEP)]
            min_calls = MIN_CALLS
        else:
            peers = [PadasipFelms(paths, TAPS, TIMING_STEP)]
            min_calls = 1  # milliseconds a sample at paper-config1's sizes: >= 0.2 s, >= 32 samples a round
        for ctl in peers:
            print(f"  {case['name']}: {ctl.name} ...", file=sys.stderr, flush=True)
            res = time_calls(ctl, inputs, rounds, min_calls=min_calls)
            block = CALL if case["form"] == "block" else 1
            out.append({"case": case["name"], "controller": ctl.name, "block": block, "precision": "float64", **res})
    return {"timings": out}


# -- this project's side (the parent) --------------------------------------------------------------------------


class Ours:
    """This project's FELMS, called as the stream callback calls it (the kernel's compiled entry point)."""

    def __init__(self, paths, taps, update, precision, rows, alpha):
        from anc_audio.control import kernels
        from anc_audio.control.felms import Felms

        self.fe = Felms(paths["G"], paths["H_i"], paths["H"], taps, references=1, update=update, max_rows=rows,
                        precision=precision)
        self.name = f"anc_audio Felms (update {update}, {precision})"
        A, M = paths["H"].shape[2], paths["H"].shape[1]
        self.u, self.e = np.zeros((rows, A)), np.zeros((rows, M))
        self.x = np.zeros((rows, 1))
        self.alpha = float(alpha)
        p0 = np.zeros((rows, paths["G"].shape[2]))
        self.kernel = kernels.entry_point(kernels.felms, p0, self.x, self.fe.arrays, self.alpha, 1.0, 1, self.u,
                                          self.e)

    def block(self, p, x):
        k = len(p)
        self.x[:k, 0] = x
        self.kernel(np.ascontiguousarray(p, float), self.x[:k], self.fe.arrays, self.alpha, 1.0, 1, self.u[:k],
                    self.e[:k])
        return self.u[:k].copy()

    @property
    def W(self):
        return self.fe.W[:, :, 0]


def ours_check(plant):
    """This project's FELMS on the plant: the block form (update = the plant's block, float32, as the bundled
    rigs) and the per-sample form (float64)."""
    best = optimum(plant)
    alpha = CHECK_STEP / best["lambda_max"]
    K, B = int(plant["taps"]), int(plant["block"])
    rows = []
    for update, precision, how in ((B, "float32", f"block {B}, float32"), (1, "float64", "per sample, float64")):
        ctl = Ours(plant_paths(plant), K, update, precision, B, alpha)
        reached, _ = closed_loop(plant, ctl)
        rows.append(check_row(f"this project's Felms, {how}", reached, best, ctl.W))
    return rows, best


def cases():
    """The timed cases: (name, form, the paths' rig, the synthetic rig of anc_audio.bench)."""
    from anc_audio import bench
    from anc_audio import rig as rigs

    c1, c3 = (rigs.load(ROOT / "rigs" / f"{n}.yaml") for n in ("paper-config1", "paper-config3"))
    return [("paper-config1, bundled settings", "block", "paper-config1", bench.case_rig(c1, TAPS)),
            ("paper-config3, bundled settings", "block", "paper-config3", bench.case_rig(c3, TAPS)),
            ("paper-config1, per sample", "per-sample", "paper-config1",
             bench.case_rig(c1, TAPS, update=1, precision="float64"))]


def dims(r):
    ch = r.channels
    return {"inner": len(ch.inner), "outer": len(ch.outer), "actuators": len(ch.actuators), "taps": r.control.taps,
            "path_taps": r.control.path_taps}


def ours_time(spec, paths, rounds):
    from anc_audio.bench import one_thread

    out = []
    for name, _, key, r in spec:
        ctl = Ours(paths[key], r.control.taps, r.control.update, r.control.precision, CALL, TIMING_STEP)
        print(f"  {name}: {ctl.name} ...", file=sys.stderr, flush=True)
        with one_thread():
            res = time_calls(ctl, random_inputs(dims(r)["inner"]), rounds)
        out.append({"case": name, "controller": "this project: " + ctl.name, "block": r.control.update,
                    "precision": r.control.precision, **res})
    return out


def ensure_env(env_dir):
    """The peers' virtualenv, made and filled on first use (a marker file records what was installed)."""
    py = env_dir / "bin" / "python"
    marker = env_dir / "anc-audio-peers.txt"
    want = " ".join([*PEER_DEPS, *(f"{k}=={v}" for k, v in PEERS.items())]) + "\n"
    if py.exists() and marker.exists() and marker.read_text() == want:
        return py
    print(f"installing the peers into {env_dir} (once) ...", file=sys.stderr, flush=True)
    steps = []
    if not py.exists():
        steps.append([sys.executable, "-m", "venv", str(env_dir)])
    steps += [[str(py), "-m", "pip", "install", "-q", *PEER_DEPS, f"adafilt=={PEERS['adafilt']}",
               f"padasip=={PEERS['padasip']}"],
              [str(py), "-m", "pip", "install", "-q", "--no-deps", f"aspcore=={PEERS['aspcore']}"]]
    for cmd in steps:
        r = subprocess.run(cmd, check=False, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        if r.returncode:
            tail = r.stdout.strip().splitlines()[-1:] or ["no output"]
            raise SystemExit(f"installing the peers failed ({' '.join(cmd[2:5])} ...): {tail[0]}")
    marker.write_text(want)
    return py


def run_peers(py, part, data, rounds):
    """Run the peers' `part` in their env; its JSON."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    env.update(dict.fromkeys(THREAD_VARS, "1"))
    env["MPLBACKEND"] = "Agg"  # aspcore imports pyplot
    r = subprocess.run([str(py), str(Path(__file__).resolve()), "--inside-peers", part, "--data", str(data),
                        "--rounds", str(rounds)], check=False, stdout=subprocess.PIPE, text=True, env=env,
                       cwd=tempfile.gettempdir())
    if r.returncode:
        raise SystemExit(f"the peers' part {part!r} failed (exit status {r.returncode}; its message above)")
    return json.loads(r.stdout)


def print_check(rows, plant):
    P = PLANT
    print(f"correctness: closed loop on a small plant ({P['mics']} mics, e = p, {P['actuators']} loudspeakers, "
          f"{P['taps']} taps, block {P['block']}, {P['samples']} samples), the residual over the last third "
          f"against the least-squares optimum (step {CHECK_STEP} / lambda_max each)")
    print(f"  {'controller':<72} {'reduction dB':>12} {'optimum dB':>10} {'diff':>6} {'|W-Wopt|/|Wopt|':>16}")
    for r in rows:
        print(f"  {r['controller']:<72} {r['reduction_db']:12.2f} {r['optimum_db']:10.2f} "
              f"{r['difference_db']:+6.2f} {r['w_relative_error']:16.3f}{'' if r['within'] else '  <- off'}")


def print_table(spec, timings):
    print("\ntimings: us per control sample, one thread, median of the rounds (ratio: over this project's)")
    print(f"  {'case':<34} {'controller':<52} {'block':>5} {'precision':>9} {'us/sample':>10} {'ratio':>7}")
    for name, _, _, r in spec:
        d = dims(r)
        rows = [t for t in timings if t["case"] == name]
        ours = next(t for t in rows if t["controller"].startswith("this project"))
        print(f"  {name} ({d['inner']} inner, {d['outer']} outer, {d['actuators']} actuators, {d['taps']} taps)")
        for t in rows:
            t["ratio_to_ours"] = t["us_per_sample"] / ours["us_per_sample"]
            few = f"  ({t['calls_per_round'] * t['samples_per_call']} samples a round)" \
                if t["calls_per_round"] * t["samples_per_call"] < 100 else ""
            print(f"  {'':<34} {t['controller']:<52} {t['block']:>5} {t['precision']:>9} "
                  f"{t['us_per_sample']:10.1f} {t['ratio_to_ours']:7.2f}{few}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="write every figure there")
    ap.add_argument("--rounds", type=int, default=3, help="timed rounds per controller (default 3; the median)")
    ap.add_argument("--peers-env", type=Path, default=DEFAULT_ENV,
                    help=f"the peers' virtualenv, made on first use (default {DEFAULT_ENV})")
    ap.add_argument("--inside-peers", choices=("check", "time"), help=argparse.SUPPRESS)
    ap.add_argument("--data", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.rounds < 1:
        ap.error("--rounds must be at least 1")
    if args.inside_peers:  # the child, in the peers' env
        res = inside_check(args.data) if args.inside_peers == "check" else inside_time(args.data, args.rounds)
        print(json.dumps(res))
        return

    from anc_audio import bench

    py = ensure_env(args.peers_env.expanduser())
    with tempfile.TemporaryDirectory(prefix="anc-audio-peers-") as tmp:
        data = Path(tmp)
        plant = make_plant(**PLANT)
        np.savez(data / "plant.npz", **plant)
        print("correctness, this project ...", file=sys.stderr, flush=True)
        rows, best = ours_check(plant)
        print("correctness, the peers ...", file=sys.stderr, flush=True)
        peers_check = run_peers(py, "check", data, args.rounds)
        rows += peers_check["rows"]
        print_check(rows, plant)
        sys.stdout.flush()  # before the progress lines on stderr
        off = [r["controller"] for r in rows if not r["within"]]
        if off:
            raise SystemExit(f"not within {TOLERANCE_DB} dB of the optimum: {'; '.join(off)}")

        spec = cases()
        paths = {key: bench.synthetic_paths(r) for _, _, key, r in spec}  # the same seed and sizes: one per rig
        np.savez(data / "paths.npz", **{f"{key}_{k}": v for key, p in paths.items() for k, v in p.items()})
        (data / "cases.json").write_text(json.dumps([{"name": n, "form": f, "paths": k} for n, f, k, _ in spec]))
        print("timings, the peers ...", file=sys.stderr, flush=True)
        peer_timings = run_peers(py, "time", data, args.rounds)["timings"]
    print("timings, this project ...", file=sys.stderr, flush=True)
    timings = ours_time(spec, paths, args.rounds)
    order = {c: i for i, c in enumerate(n for n, *_ in spec)}
    timings = sorted(timings + peer_timings, key=lambda t: order[t["case"]])  # stable: ours first in each case
    print_table(spec, timings)
    slow = [t for t in peer_timings if t["calls_per_round"] * t["samples_per_call"] < 100]
    note = "; ".join([f"{t['controller']} timed on {t['calls_per_round'] * t['samples_per_call']} samples a round "
                      f"({t['us_per_sample'] / 1e3:.1f} ms a sample)" for t in slow]
                     + ["the peers run in float64 (aspcore's FilterSum is float64 only)"])
    print(f"\n{note}", flush=True)
    import numba

    out = {"rounds": args.rounds, "samples_per_call": CALL, "min_round_s": MIN_S, "min_calls": MIN_CALLS,
           "cases": [{"name": n, "form": f, **dims(r), "update": r.control.update, "precision": r.control.precision}
                     for n, f, _, r in spec],
           "timings": timings,
           "correctness": {"plant": PLANT, "step_over_lambda_max": CHECK_STEP, "lambda_max": best["lambda_max"],
                           "optimum_db": best["reduction_db"], "tolerance_db": TOLERANCE_DB, "rows": rows},
           "versions": {"peers_env": peers_check["versions"], "peers_python": peers_check["python"],
                        "numpy": np.__version__, "numba": numba.__version__, "python": platform.python_version()},
           "machine": {"cpu_count": os.cpu_count(), "cpus_usable": len(os.sched_getaffinity(0)),
                       "processor": platform.processor() or platform.machine()},
           "peers_env": str(args.peers_env.expanduser()), "note": note}
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
