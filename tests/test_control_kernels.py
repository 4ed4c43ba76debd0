"""The controller's FELMS kernel against the plain NumPy FELMS, for any split into blocks."""

import numpy as np
import pytest

from anc_audio.control.felms import Felms
from naive import felms as felms_reference

N_I, M_O, A, R, K, LG, LI, J = 3, 2, 2, 1, 4, 3, 5, 6


@pytest.fixture(scope="module")
def case():
    rng = np.random.default_rng(0)
    n = 10000
    t = np.arange(n)
    x = np.sin(2 * np.pi * 0.07 * t)[:, None]
    p = rng.standard_normal((n, N_I)) * 0.1 + np.sin(2 * np.pi * 0.07 * t[:, None] + rng.uniform(0, 6, N_I))
    G = rng.standard_normal((LG, M_O, N_I)) * 0.3
    H_i = rng.standard_normal((LI, M_O, A)) * 0.3
    H = rng.standard_normal((J, M_O, A)) * 0.3
    W0 = rng.standard_normal((K, A, R)) * 0.01
    return p, x, G, H_i, H, W0


def run_kernel(case, blocks, update=1, precision="float64", rows=64, alpha=1e-3, gamma=0.9999, precondition=None,
               equalise=None, packed=False):
    """The kernel called on consecutive `blocks` (each cut into calls of at most `rows` samples: from 16 on,
    the windows are columns of its products, below they are rows), its large products through BLAS or, `packed`,
    through the packed path matrices (anc_audio.dsp.gemm; None: as the FELMS chooses)."""
    p, x, G, H_i, H, W0 = case
    fe = Felms(G, H_i, H, K, R, update=update, max_rows=rows, precision=precision, precondition=precondition,
               packed=packed)
    assert fe.across == (rows >= 16) and (packed is None or fe.packed == packed)
    fe.W = W0
    fe.equalise(equalise)
    u, e, i = np.zeros((len(p), A)), np.zeros((len(p), M_O)), 0
    for b in blocks:
        u[i:i + b], e[i:i + b] = fe.run(p[i:i + b], x[i:i + b], alpha, gamma)
        i += b
    return u, e, fe.W


LAYOUTS = [(1, 64, False), (16, 64, False), (16, 8, False), (1, 64, True), (16, 64, True)]


@pytest.mark.parametrize("update, rows, packed", LAYOUTS)
def test_felms_kernel_equals_numpy(case, update, rows, packed):
    u_ref, e_ref, W_ref = felms_reference(*case, alpha=1e-3, gamma=0.9999, update=update)
    u, e, W = run_kernel(case, [64] * 156 + [16], update, rows=rows, packed=packed)
    assert np.abs(u - u_ref).max() < 1e-9 and np.abs(e - e_ref).max() < 1e-9 and np.abs(W - W_ref).max() < 1e-9
    assert np.abs(W - case[5]).max() > 1e-3  # it adapted


@pytest.mark.parametrize("update, rows, packed", LAYOUTS)
def test_felms_kernel_is_invariant_to_the_block_split(case, update, rows, packed):
    """Calls of fewer samples than a register tile's columns too: the packed products' padding columns."""
    whole = run_kernel(case, [10000], update, rows=rows, packed=packed)
    rng = np.random.default_rng(1)
    cuts = np.diff(np.r_[0, np.sort(rng.choice(np.arange(1, 10000), 300, replace=False)), 10000])
    for blocks in (cuts, [7] * 1428 + [4], [1] * 10000):
        split = run_kernel(case, blocks, update, rows=rows, packed=packed)
        for a, b in zip(whole, split):
            assert np.abs(a - b).max() < 1e-12


PRECONDITIONED = [(1, 64, 2, 0), (16, 64, 2, 0), (16, 8, 2, 0), (1, 4, 2, 0), (1, 64, 7, 3), (16, 8, 7, 3),
                  (1, 4, 7, 3), (16, 64, 12, 6)]


@pytest.mark.parametrize("update, rows, taps, delay, packed", [c + (False,) for c in PRECONDITIONED]
                         + [c + (True,) for c in PRECONDITIONED if c[1] >= 16])
def test_preconditioned_felms_kernel_equals_numpy_for_any_split(case, update, rows, taps, delay, packed):
    """f(n) <- sum_l P_l f(n - l) (two taps: the tonal form; more, with the gradient delayed: the band's),
    carried across calls and layouts: the kernel against the NumPy form."""
    rng = np.random.default_rng(5)
    P = (rng.standard_normal((taps, A, A)) / taps, delay)
    u_ref, e_ref, W_ref = felms_reference(*case, alpha=1e-3, gamma=0.9999, update=update, precondition=P)
    u, e, W = run_kernel(case, [37] * 270 + [10], update, rows=rows, precondition=P, packed=packed)
    assert np.abs(u - u_ref).max() < 1e-9 and np.abs(e - e_ref).max() < 1e-9 and np.abs(W - W_ref).max() < 1e-9
    plain = run_kernel(case, [37] * 270 + [10], update, rows=rows, packed=packed)[2]
    assert np.abs(W - plain).max() > 1e-3  # the preconditioner changed the path it took


@pytest.mark.parametrize("update, rows, taps, delay", [(1, 64, 1, 0), (16, 64, 1, 0), (16, 8, 7, 3), (1, 4, 7, 3),
                                                      (32, 64, 12, 6)])
def test_equalised_felms_kernel_equals_numpy_for_any_split(case, update, rows, taps, delay):
    """Each update's summed gradient times Q over the taps (a Q of no symmetry: the lag order must be right),
    with and without the path's preconditioner: the kernel against the NumPy form."""
    rng = np.random.default_rng(7)
    Q = np.eye(R * K) + 0.3 * rng.standard_normal((R * K, R * K))
    P = None if taps == 1 else (rng.standard_normal((taps, A, A)) / taps, delay)
    u_ref, e_ref, W_ref = felms_reference(*case, alpha=1e-3, gamma=0.9999, update=update, precondition=P,
                                          equalise=Q)
    u, e, W = run_kernel(case, [37] * 270 + [10], update, rows=rows, precondition=P, equalise=Q)
    assert np.abs(u - u_ref).max() < 1e-9 and np.abs(e - e_ref).max() < 1e-9 and np.abs(W - W_ref).max() < 1e-9
    plain = run_kernel(case, [37] * 270 + [10], update, rows=rows, precondition=P)[2]
    assert np.abs(W - plain).max() > 1e-3  # the equaliser changed the path it took


@pytest.mark.parametrize("update, rows", [(1, 64), (16, 64), (16, 8), (32, 4)])
def test_tonewise_felms_kernel_equals_numpy_for_any_split(case, update, rows):
    """Several tones preconditioned at each update: the summed gradient's component at each tone, times its target,
    as the least-norm taps of that response (a NumPy least-squares form, not the kernel's matrices), carried
    across calls and layouts; and it moves W's response at one tone without touching the other's."""
    from anc_audio.control.felms import Tonewise

    rng = np.random.default_rng(11)
    w = 2 * np.pi * np.array([0.07, 0.13])
    targets = rng.standard_normal((2, A, A)) + 1j * rng.standard_normal((2, A, A))
    u_ref, e_ref, W_ref = felms_reference(*case, alpha=1e-4, gamma=0.9999, update=update, tonewise=(targets, w))
    u, e, W = run_kernel(case, [37] * 270 + [10], update, rows=rows, alpha=1e-4, precondition=Tonewise(targets, w))
    assert np.abs(u - u_ref).max() < 1e-9 and np.abs(e - e_ref).max() < 1e-9 and np.abs(W - W_ref).max() < 1e-9
    # one tone's target zero: W's response at that tone never moves from W0's
    only = Tonewise(targets * np.array([1.0, 0.0])[:, None, None], w)
    W1 = run_kernel(case, [37] * 270 + [10], update, rows=rows, alpha=1e-4, gamma=1.0, precondition=only)[2]
    resp = [np.einsum("k,kar->ar", np.exp(-1j * w[1] * np.arange(K)), M) for M in (W1, case[5])]
    assert np.abs(resp[0] - resp[1]).max() < 1e-12 and np.abs(W1 - case[5]).max() > 1e-3


def test_the_reference_equaliser_gives_every_mode_of_band_limited_noise_nearly_one_gain():
    """Band-limited noise (a 40-480 Hz band-pass at 1.2 kHz) has eigenmodes over 32 taps from its full power
    down to nothing (its band's edges and beyond): equalised, every mode with a tenth of the strongest's power or
    more has a gain of at least 0.9, the strongest 1, none more."""
    from scipy.linalg import toeplitz

    from anc_audio.control.controller import noise_filter
    from anc_audio.control.felms import reference_equaliser

    h = noise_filter((40.0, 480.0), 1200.0)
    r = np.correlate(h, h, "full")[len(h) - 1:]
    Rxx = toeplitz(r[:32])
    lam, vec = np.linalg.eigh(Rxx)
    assert lam[0] < 1e-3 * lam[-1]  # the spread the plain FELMS converges through
    Q = reference_equaliser(r, 32, 1e-2)
    gains = np.einsum("ik,ij,jk->k", vec, Rxx @ Q, vec)
    assert gains.max() == pytest.approx(1.0, abs=1e-9) and np.all(gains <= 1 + 1e-9)
    assert np.all(gains[lam >= 0.1 * lam[-1]] >= 0.9)
    assert np.allclose(Rxx @ Q, (Rxx @ Q).T, atol=1e-9)  # Q commutes with R_xx: the modes stay R_xx's


def test_the_tonal_preconditioner_inverts_h_at_f0_on_the_modes_it_keeps():
    from anc_audio.control.felms import tonal_preconditioner

    rng = np.random.default_rng(2)
    U, _ = np.linalg.qr(rng.standard_normal((5, 5)) + 1j * rng.standard_normal((5, 5)))
    V, _ = np.linalg.qr(rng.standard_normal((3, 3)) + 1j * rng.standard_normal((3, 3)))
    s = np.array([2.0, 0.5, 1e-3])  # gains s^2: 4, 0.25, 1e-6
    H = U[:, :3] @ np.diag(s) @ V.conj().T
    w0 = 2 * np.pi * 280 / 1200
    (P0, P1), delay = tonal_preconditioner(H, w0, delta=1e-4 * 4)
    assert delay == 0
    Pc = P0 + P1 * np.exp(-1j * w0)  # the two-tap filter's response at f0
    gains = V.conj().T @ Pc @ (H.conj().T @ H) @ V  # in the modes of H: 1, 1, then 0 for the weak one
    np.testing.assert_allclose(gains, np.diag([1.0, 1.0, 0.0]), atol=1e-9)


@pytest.mark.parametrize("packed", [False, True])
def test_felms_in_single_precision_follows_double(case, packed):
    u64, e64, W64 = run_kernel(case, [64] * 156 + [16], 16)
    u32, e32, W32 = run_kernel(case, [64] * 156 + [16], 16, precision="float32", packed=packed)
    assert np.abs(e32 - e64).max() < 1e-4 * np.abs(e64).max()
    assert np.abs(u32 - u64).max() < 1e-4 * np.abs(u64).max()
    assert np.abs(W32 - W64).max() < 1e-4 * np.abs(W64).max()


def test_no_compiled_function_takes_more_than_twelve_parameters():
    """The kernels take their arrays grouped per stage (namedtuples), never a long positional list."""
    import importlib
    import inspect
    import pkgutil

    from numba.core.registry import CPUDispatcher

    import anc_audio

    counts = {}
    for info in pkgutil.walk_packages(anc_audio.__path__, "anc_audio."):
        if info.name.endswith("__main__"):
            continue
        module = importlib.import_module(info.name)
        for name, f in vars(module).items():
            if isinstance(f, CPUDispatcher) and f.__module__ == module.__name__:
                counts[f"{info.name}.{name}"] = len(inspect.signature(f.py_func).parameters)
    assert counts["anc_audio.control.kernels.process_block"] == 12
    assert "anc_audio.control.kernels.felms" in counts and "anc_audio.dsp.kernels.decimate" in counts
    assert {k: n for k, n in counts.items() if n > 12} == {}


def test_the_entry_point_is_the_compiled_form_for_those_types_only(case):
    from anc_audio.control import kernels

    p, x, G, H_i, H, W0 = case
    fe = Felms(G, H_i, H, K, R, update=4, max_rows=64)
    fe.W = W0
    args = (p[:64], x[:64], fe.arrays, 1e-3, 0.9999, 1, np.zeros((64, A)), np.zeros((64, M_O)))
    entry = kernels.entry_point(kernels.felms, *args)
    assert entry is kernels.felms.overloads[kernels.felms.signatures[0]].entry_point  # float64
    saved = [a.copy() for a in fe.state_arrays()]
    entry(*args)
    u_entry, W_entry = args[6].copy(), fe.W
    for a, b in zip(fe.state_arrays(), saved):
        a[...] = b
    kernels.felms(*args)
    assert np.array_equal(args[6], u_entry) and np.array_equal(fe.W, W_entry)
    with pytest.raises(TypeError, match=r"^felms has no compiled form for \(array\(float32, 2d, C\), "):
        kernels.entry_point(kernels.felms, p[:64].astype(np.float32), *args[1:])


def test_the_band_preconditioner_inverts_h_over_the_band_with_its_delay():
    """A causal FIR P with P(w) (H^H H + delta I)(w) = exp(-j w D) I at every frequency of the band: through
    it every mode of H at every frequency converges at one rate, D samples later."""
    from anc_audio.control.felms import band_preconditioner
    from anc_audio.dsp.fir import response

    rng = np.random.default_rng(4)
    H = rng.standard_normal((8, 5, 3)) * np.exp(-np.arange(8) / 3)[:, None, None]
    band, rate = (100.0, 400.0), 1200.0
    f = np.linspace(*band, 61)
    Hf = response(H, f, rate)
    s2 = np.linalg.svd(Hf, compute_uv=False) ** 2
    delta = 1e-3 * s2.max()
    P, D = band_preconditioner(H, band, rate, delta)
    assert P.shape == (64, 3, 3) and D == 32 and np.isrealobj(P)
    Pf = response(P, f, rate)
    gain = np.einsum("fab,fbc->fac", Pf, np.conj(Hf.transpose(0, 2, 1)) @ Hf + delta * np.eye(3))
    want = np.exp(-2j * np.pi * f * D / rate)[:, None, None] * np.eye(3)
    err = np.abs(gain - want).max(axis=(1, 2))
    assert err.max() < 0.1 and np.median(err) < 0.02, err  # measured 0.047 at the worst frequency (the band's
    # edges), 0.010 in the median; the weakest mode at 1/80 of the strongest


def test_the_output_limit_clips_silences_what_is_not_finite_and_keeps_each_actuators_peak():
    """The block kernel's last stage against NumPy: clipped to +-limit, NaN and +-Inf played as 0, into the
    actuators' device columns in any order; each actuator's peak and the block's."""
    from anc_audio.control.kernels import _limit

    rng = np.random.default_rng(3)
    y = rng.standard_normal((37, 5)) * 0.4
    y[3, 1], y[8, 2], y[9, 4], y[10, 0] = np.nan, np.inf, -np.inf, -7.0
    limit = 0.5
    want = np.where(np.isfinite(y), np.clip(y, -limit, limit), 0.0)
    for cols in ([0, 1, 2, 3, 4], [6, 2, 4, 0, 1]):
        cols = np.array(cols, np.int64)
        out = np.full((40, 7), 9.0, np.float32)
        peaks = np.full(5, 3.0)
        peak = _limit(y, out, 37, cols, limit, peaks)
        assert np.array_equal(out[:37, cols], want.astype(np.float32))
        others = np.setdiff1d(np.arange(7), cols)
        assert np.all(out[:, others] == 9.0) and np.all(out[37:] == 9.0)  # nothing else written
        assert np.array_equal(peaks, np.abs(want).max(axis=0)) and peak == np.abs(want).max() == limit
    quiet = np.zeros((4, 5))
    assert _limit(quiet, np.zeros((4, 5), np.float32), 4, np.arange(5), limit, peaks) == 0.0


@pytest.mark.parametrize("frames", [0, 1, 6, 7])
def test_the_input_watch_takes_each_inputs_extremes_and_passes_over_a_nan(frames):
    """Two rows at a time, and the odd last one: each column's max and min as NumPy's over its finite samples."""
    from anc_audio.control.watch_kernels import _extremes

    rng = np.random.default_rng(frames)
    raw = rng.standard_normal((8, 9)).astype(np.float32)
    if frames > 1:
        raw[0, 2] = raw[frames - 1, 3] = np.nan  # the first of a pair, and the second (or the odd last row)
        raw[:frames, 4] = np.nan  # a column of NaN only
    hi, lo = np.full(9, -np.inf, np.float32), np.full(9, np.inf, np.float32)
    _extremes(raw, frames, 9, hi, lo)
    want_hi = np.nanmax(np.vstack([raw[:frames], np.full((1, 9), -np.inf, np.float32)]), axis=0)
    want_lo = np.nanmin(np.vstack([raw[:frames], np.full((1, 9), np.inf, np.float32)]), axis=0)
    assert np.array_equal(hi, want_hi) and np.array_equal(lo, want_lo)


def test_paths_swapped_into_a_packed_felms_are_those_its_products_read(case):
    """with_paths packs the new GH and Hm too: the packed FELMS goes on as the BLAS one does, and differently from
    one whose paths stayed."""
    p, x, G, H_i, H, W0 = case
    new = (-0.5 * G, 0.7 * H_i[:, :, ::-1], H[::-1])
    runs = {}
    for packed, swap in ((False, True), (True, True), (True, False)):
        fe = Felms(G, H_i, H, K, R, update=16, max_rows=64, packed=packed)
        fe.W = W0
        u1, e1 = fe.run(p[:3000], x[:3000], 1e-3, 0.9999)
        if swap:
            fe.with_paths(*new)
        u2, e2 = fe.run(p[3000:], x[3000:], 1e-3, 0.9999)
        runs[packed, swap] = np.r_[u1, u2], np.r_[e1, e2]
    for a, b in zip(runs[True, True], runs[False, True]):
        assert np.abs(a - b).max() < 1e-9
    assert np.abs(runs[True, True][1] - runs[True, False][1]).max() > 1e-2
