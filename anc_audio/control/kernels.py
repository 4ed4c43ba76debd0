"""Compiled kernels of the controller (numba only; docs/design.md sections 6 and 7).

:func:`felms` is the filtered-error LMS of the paper (section 2.3, eq. 8-10)
with the scattered-error estimator::

    u(n) = sum_k W_k x(n-k)
    e(n) = sum_j G_j p(n-j) + sum_j H_i,j u(n-j)          estimate of the scattered noise
    f(n) = sum_{j=0}^{J-1} H_j^T e(n-J+1+j)                adjoint (time-reversed, transposed) filtering
    W_k <- gamma W_k - alpha f(n) x(n-J+1-k)^T

with W changing once per update block of B control samples (B = 1: the
per-sample form), so that each product runs over a block's samples at once as
a matrix product (BLAS). Equalised (``ist[EQUALISE]``), each update block's
summed gradient over the taps is multiplied by Q (the reference's regularised
inverse autocorrelation, :func:`~anc_audio.control.felms.reference_equaliser`):
each of its eigenmodes then converges at nearly one rate (band-limited noise has
weak ones at its band's edges).

:func:`process_block` is the whole per-block work that the stream callback
calls once: decimation of the inputs to the control rate, reference, FELMS,
safety (ramp, fade, watchdog), interpolation back to the device rate, the
output limit and the primary's drive. Every array is preallocated by
:class:`~anc_audio.control.controller.Controller`; nothing here allocates.
Both compile for float64 and float32 paths and filters.
"""

from collections import namedtuple

import numpy as np
from numba import float32, float64, int64, njit, types, uint64

from ..dsp import gemm, kernels as dsp
from .slots import (  # noqa: F401 - the named slots, also read through this module
    FILLED, SINCE_UPDATE, LEAK, WIN_Z, WIN_E, TAPS_W, UPDATE, ACROSS, PRECONDITION, PRE_DELAY, EQUALISE, PACKED,
    TONEWISE, FELMS_SLOTS,
    MODE, ALPHA, GAMMA,
    GAIN, BASELINE, LEVEL, HOLD, REASON, CONTROL_INDEX, DEVICE_INDEX, HOLD_CAUSE, HOLD_INPUT, BLOCKS, STATE_SLOTS,
    NOT_HELD, HELD_XRUN, HELD_CLIPPING, HELD_FLAT, HELD_LOW, IN_LAST, IN_FLAT, IN_CLIP_FROM, IN_CLIP_LAST,
    IN_LOW_FROM, IN_POWER, IN_OK_FROM, INPUT_SLOTS, LOG_FIELDS, REF_TONE, REF_NOISE, REF_TRACK, OFF, RAMPING,
    ADAPTING, FROZEN, DIVERGED, STOPPED, NO_REASON, REASON_NAN, REASON_NORM, REASON_ERROR, LOG_MODE, LOG_REASON,
    LOG_E_POWER, LOG_W_NORM2, LOG_PEAK, LOG_SAMPLES, LOG_XRUN, LOG_FAULTS, TR_PHASE, TR_OMEGA, TR_RAMP, TR_ERROR,
    TRACKER_SLOTS)
from .reference_kernels import Feedback, Noise, Reference, Tracker, feedback_push, gaussian, reference  # noqa: F401
from .watch_kernels import lock_in, watch_inputs

_OPTS = dict(nogil=True, cache=True)  # never fastmath: it would hide a NaN from a diverging filter

# The kernels' arguments, one namedtuple per stage: numba types a namedtuple field by field (and caches it, which
# it cannot do for a jitclass), so a field is read by name and two arrays of one type cannot be swapped.
Ports = namedtuple("Ports", "in_cols act_cols primary_col ref_col inner outer")
Ports.__doc__ = """Where the block's signals are: `in_cols` the device inputs decimated (inner mics, outer mics,
then the reference if one is read), `act_cols` the actuators' outputs, `primary_col` the primary's output (-1:
none), `ref_col` the reference's position in `in_cols` or REF_TONE / REF_NOISE; `inner`, `outer`: N_i, M_o."""
Signals = namedtuple("Signals", "x u e")
Signals.__doc__ = """A block's control-rate signals: the reference x (k x R), the drives u (k x A + 1: the last
column is the primary's generated broadband drive) and the estimate e (k x M_o)."""
FelmsArrays = namedtuple("FelmsArrays", "GH Hm WmT GamT zh eh xh work uo eo fo GtT ist P fh fw Q GHp Hmp pw Pt Qt tw")
FelmsArrays.__doc__ = "The FELMS's paths, filters, histories and scratch, laid out by :class:`~.felms.Felms`."
Steering = namedtuple("Steering", "state settings")
Steering.__doc__ = "The float state (slots MODE .. DEVICE_INDEX), steered by the main thread, and the Settings."
Settings = namedtuple("Settings", "rate_hz ramp_s fade_s w_max error_rise output_limit smoothing "
                      "hold_samples primary_level clip_level flat_frames low_frames clip_gap_frames "
                      "lockin_samples")
Settings.__doc__ = """The controller's constants: the tone's frequency and the control rate, the ramp-in and
fade-out times, the bound on |W|, the watchdog's error rise, the output limit (full scale 1), the weight of a
block's |e|^2 in the smoothed level per control sample, the adaptation held after an xrun or an input's fault
(control samples), the primary's drive level; the input watch's thresholds: the magnitude that counts as
clipped, the device frames of repeated samples that make an input flat and of blocks below its floor that make
it dead, and the gap without a clipped sample that ends a clipping; the control samples per lock-in window."""
Prediction = namedtuple("Prediction", "taps lead window hist pos y pw band rings sums snapshots")
Prediction.__doc__ = """The mics predicted in the time domain from the drives and the reference (the health over a
broadband reference's band), a block at a time (:func:`prediction` builds it): each mic the sum over the sources
(the A actuators' drives as played, then the reference x) of their FIRs after bulk delays through the whole chain,
as one product of `taps` (packed, :mod:`anc_audio.dsp.gemm`: mics x sources `window`, each source's FIRs placed at
their delays less the least of that source's, `lead`) with the windows of the sources' linear history `hist`
(sources x time: source s's sample of time t in column t + lead[s], so that one window start serves every source;
``pos[0]`` the column of the next time, ``pos[1]`` the position of `rings`), into `y` (mics x the block's samples;
`pw` the product's scratch); each mic's residual (measured less predicted) and prediction through the band-pass
`band` (the control band: outside it the FIRs are not fitted, and a reference input's primary may play there),
from their doubled rings `rings` (2 mics x 2 len(band)); the running sums from the stream's start of each mic's
squared band-passed residual and prediction (`sums`: mics x 2), copied into `snapshots` (S x mics x 2) with the
lock-in's. No taps (window 0): nothing predicted; no band: not filtered."""


def prediction(delay, taps, band, rows, snapshots):
    """The :class:`Prediction` of the FIRs `taps` (mics x sources x K, lag first) after `delay` (mics x sources,
    control samples) for blocks of up to `rows` control samples, with the band-pass `band` (empty: none) and
    `snapshots` snapshots of the sums. No mics or no taps: nothing predicted."""
    delay, taps = np.asarray(delay, np.int64), np.asarray(taps, float)
    mics, S, K = taps.shape
    rows = max(int(rows), 1)
    if mics == 0 or K == 0:
        lead, window, packed = np.zeros(S, np.int64), 0, np.zeros(0)
    else:
        lead = delay.min(axis=0)
        window = K + int((delay - lead).max())
        full = np.zeros((mics, S, window))
        for m in range(mics):
            for s in range(S):
                start = window - K - (delay[m, s] - lead[s])  # the oldest tap's place in the window
                full[m, s, start:start + K] = taps[m, s, ::-1]
        packed = gemm.pack(full.reshape(mics, S * window))
    ahead = int(lead.max(initial=0))
    hist = np.zeros((S, max(window - 1, 0) + ahead + 2 * rows))
    return Prediction(packed, lead, window, hist, np.array([max(window - 1, 0), 0], np.int64), np.zeros(mics * rows),
                      np.zeros(gemm.scratch_size(mics, rows, np.float64)), np.asarray(band, float),
                      np.zeros((2 * mics, 2 * len(band))), np.zeros((mics, 2)), np.zeros((snapshots, mics, 2)))


Watch = namedtuple("Watch", "inputs floor freeze work lockin_w lockin snapshots taken pred")
Watch.__doc__ = """The input watch: per input of Ports.in_cols, its state (`inputs`, columns IN_LAST ..), the
mean square below which a block counts as dead (`floor`, 0: no level check; set by the main thread once the
expected levels are known) and whether its fault holds adaptation (`freeze`: the inner mics and the reference,
those the FELMS reads); `work` (2 x inputs) is scratch; `lockin` (inputs + A + 1, 2 W) the running sums, from
the stream's start, of the decimated inputs, the drives u (as played) and the reference x times exp(-j w n) for
each of the W frequencies `lockin_w` (rad per control sample; real, imaginary), n the control sample, copied
into the ring `snapshots` (S, inputs + A + 1, 2 W) every ``settings.lockin_samples`` control samples
(``taken[0]`` so far): the main thread's phasors over those windows of audio, however late it looks, for the
calibration's health at f0; `pred` the same windows' residuals of the mics predicted over the band (Prediction)."""
Record = namedtuple("Record", "log signals position peaks")
Record.__doc__ = """What the main thread reads back: the per-block `log` (LOG_FIELDS) and the recorded control-rate
`signals` (outer mics, estimate e, reference), both rings (block b in log row b, sample i in signals row i, modulo
their rows), how many samples were recorded (``position[0]``) and each actuator's peak output in the last block
(`peaks`, full scale 1)."""


def tuple_type(cls, **fields):
    """The numba type of the namedtuple `cls` with these numba types for its fields."""
    return types.BaseTuple.from_types([fields[f] for f in cls._fields], cls)


def entry_point(kernel, *args):
    """The compiled form of `kernel` for these arguments, to call without numba's per-call dispatch.

    The dispatcher types every argument again at each call, and it types a
    namedtuple in Python: about 7 us per block of paper-config3's 38 us
    (measured here), for arguments whose types cannot change between blocks.
    An array argument matches a signature's array of its dtype and dimensions
    in the same layout or in any layout ('A'). TypeError when `kernel` was
    not compiled for them.
    """
    from numba import typeof

    actual = [typeof(a) for a in args]

    def fits(want, got):
        if isinstance(want, types.Array) and isinstance(got, types.Array):
            return want.dtype == got.dtype and want.ndim == got.ndim and want.layout in ("A", got.layout)
        return want == got

    for sig, compiled in kernel.overloads.items():
        if len(sig) == len(actual) and all(fits(w, g) for w, g in zip(sig, actual)):
            return compiled.entry_point
    raise TypeError(f"{kernel.__name__} has no compiled form for ({', '.join(map(str, actual))})")


@njit(**_OPTS)
def _windows(hist, start, length, rows, work, across):
    """Toeplitz matrix, built in `work`, of the `rows` windows of `length` samples of the channel-major
    history `hist` (channels x time) that start at columns ``start + i``: window i flattened channel by
    channel (oldest sample first) is row i, or column i when `across`. Every copy is a contiguous run."""
    C = hist.shape[0]
    width = C * length
    if across:
        T = work[:width * rows].reshape((width, rows))
        for c in range(C):
            for j in range(length):
                for i in range(rows):
                    T[c * length + j, i] = hist[c, start + j + i]
    else:
        T = work[:width * rows].reshape((rows, width))
        for i in range(rows):
            for c in range(C):
                for j in range(length):
                    T[i, c * length + j] = hist[c, start + i + j]
    return T


@njit(**_OPTS)
def _product(M, T, out, rows, across):
    """Path matrix `M` applied to the windows `T`, into `out` (flat): ``M @ T`` (outputs x samples) when
    `across`, else ``T @ M`` (samples x outputs). Read sample i, output j at ``_at(...)``."""
    if across:
        np.dot(M, T, out[:M.shape[0] * rows].reshape((M.shape[0], rows)))
    else:
        np.dot(T, M, out[:M.shape[1] * rows].reshape((rows, M.shape[1])))


@njit(**_OPTS)
def _at(i, j, outputs, rows, across):
    """Flat index of sample i, output j in a product of :func:`_product`."""
    return j * rows + i if across else i * outputs + j


def felms_arrays_type(t):
    """The numba type of FelmsArrays in precision `t` (float64 or float32)."""
    m, v = t[:, ::1], t[::1]
    return tuple_type(FelmsArrays, GH=m, Hm=m, WmT=m, GamT=m, zh=m, eh=m, xh=m, work=v, uo=v, eo=v, fo=v, GtT=m,
                      ist=int64[::1], P=t[:, :, ::1], fh=m, fw=v, Q=m, GHp=v, Hmp=v, pw=v, Pt=t[:, :, ::1],
                      Qt=t[:, :, ::1], tw=t[:, :, ::1])


@njit(**_OPTS)
def _tonewise(fe, tones):
    """GtT <- sum_t Re(T_t) GamT R_t + Im(T_t) GamT S_t: the update block's summed gradient preconditioned at each
    of the `tones` (:meth:`~anc_audio.control.felms.Felms.tonewise_layout`): its component at tone t, a complex
    gradient per actuator, times that tone's (H^H H)^-1 on the modes kept, moving W's response at that tone only,
    with no delay. `fe.Pt` holds Re(T_t) then Im(T_t) (A x A), `fe.Qt` R_t then S_t (R K x R K, in WmT's column
    layout), `fe.tw` two A x R K products."""
    for q in range(fe.GtT.shape[0]):
        for c in range(fe.GtT.shape[1]):
            fe.GtT[q, c] = 0.0
    for t in range(tones):
        for part in range(2):
            np.dot(fe.Pt[part * tones + t], fe.GamT, fe.tw[0])
            np.dot(fe.tw[0], fe.Qt[part * tones + t], fe.tw[1])
            for q in range(fe.GtT.shape[0]):
                for c in range(fe.GtT.shape[1]):
                    fe.GtT[q, c] += fe.tw[1][q, c]


@njit(**_OPTS)
def _precondition(fe, rows, across):
    """f(n) <- sum_l P_l f(n - l) over the `rows` samples in `fo`, l < Lp (the previous calls' last Lp - 1 f in
    `fh`, newest last): a filter whose response is (H^H H + delta I)^-1 (at f0 for a tone, the tonal
    preconditioned FELMS; over the band, delayed by ``ist[PRE_DELAY]`` samples, for broadband), so that every
    mode of H converges at one rate. `fw` holds the shifted f, a tap's product and the sum. Each P_l is
    stored transposed when the samples are rows (like GH and Hm)."""
    Lp, A = fe.P.shape[0], fe.P.shape[1]
    n = A * rows
    H = fe.fh.shape[0]  # Lp - 1
    Fs = fe.fw[:n]
    T = fe.fw[n:2 * n]
    Y = fe.fw[2 * n:3 * n]
    for q in range(n):
        Y[q] = 0.0
    for lag in range(Lp):
        for i in range(rows):  # f(n_i - lag): this call's, or the history's
            j = i - lag
            for a in range(A):
                v = fe.fo[_at(j, a, A, rows, across)] if j >= 0 else fe.fh[H + j, a]
                Fs[_at(i, a, A, rows, across)] = v
        if across:  # f is A x rows, a sample per column
            np.dot(fe.P[lag], Fs.reshape((A, rows)), T.reshape((A, rows)))
        else:  # f is rows x A, a sample per row
            np.dot(Fs.reshape((rows, A)), fe.P[lag], T.reshape((rows, A)))
        for q in range(n):
            Y[q] += T[q]
    # the history: the last Lp - 1 samples of f, before f is overwritten
    for h in range(H):
        j = rows - H + h  # the sample of this call that becomes history row h (negative: an older row)
        for a in range(A):
            fe.fh[h, a] = fe.fo[_at(j, a, A, rows, across)] if j >= 0 else fe.fh[h + rows, a]
    for q in range(n):
        fe.fo[q] = Y[q]


def _felms_signature(t):
    return types.void(float64[:, :], float64[:, :], felms_arrays_type(t), float64, float64, int64, float64[:, :],
                      float64[:, :])


@njit([_felms_signature(float64), _felms_signature(float32)], **_OPTS)
def felms(p, x, fe, alpha, gamma, adapt, u_out, e_out):
    """Run the FELMS over the k control samples of `p` (k x N_i) and `x` (k x R).

    W changes every ``ist[UPDATE]`` control samples (counted across calls, so
    any split of the signals gives the same result): u(n) uses the W of its
    update block, the gradient of the block's samples is summed and applied
    at its end (leakage gamma per sample). With an update every sample this
    is the per-sample FELMS above; longer update blocks turn every product
    into one matrix product over the block's samples (BLAS), the form that
    large rigs need. With ``adapt == 0`` W stays as it is.

    Layout of `fe` (:class:`FelmsArrays`, built by
    :class:`~anc_audio.control.felms.Felms`): the histories zh = [p | u]
    (N_i + A channels), eh (M_o) and xh (R) are channel-major (channels x
    time, oldest column first), sharing the fill count ``ist[FILLED]``; a
    window of L samples flattened channel by channel is one row (or column,
    ``ist[ACROSS]``) of a Toeplitz matrix, so that the windows of [p u] times
    GH are e, those of e times Hm are f and those of x times W are u. GH and
    Hm are stored transposed when ``ist[ACROSS]``: BLAS runs fastest that way
    for many samples per product, the other way for few. With
    ``ist[PACKED]`` (across only) the two large products read GH's and Hm's
    packed copies GHp, Hmp instead, and the windows of zh and eh where they
    lie (:func:`anc_audio.dsp.gemm.windows_product`, scratch `pw`).
    `work` is scratch for the windows (with a tile's room after them), `uo`,
    `eo`, `fo` for the products (flat), GtT (A x K R) for the block's
    gradient. `u_out`, `e_out` get u and e in float64.
    """
    GH, Hm, WmT, GamT, zh, eh, xh, work = fe.GH, fe.Hm, fe.WmT, fe.GamT, fe.zh, fe.eh, fe.xh, fe.work
    uo, eo, fo, GtT, ist = fe.uo, fe.eo, fe.fo, fe.GtT, fe.ist
    n_i = p.shape[1]
    A = WmT.shape[0]
    Mo = eh.shape[0]
    R = xh.shape[0]
    C = zh.shape[0]
    L, J, K, B = ist[WIN_Z], ist[WIN_E], ist[TAPS_W], ist[UPDATE]
    across = ist[ACROSS] != 0
    cap = uo.shape[0] // A  # the most samples per product
    depth = zh.shape[1] - cap  # samples of history kept before the newest ones
    k = p.shape[0]
    done = 0
    while done < k:
        rows = min(k - done, B - ist[SINCE_UPDATE], cap)
        if ist[FILLED] + rows > zh.shape[1]:  # keep the last `depth` samples, at the start
            s = ist[FILLED] - depth  # > 0: the copy runs forward over no sample it still needs
            for c in range(C):
                for j in range(depth):
                    zh[c, j] = zh[c, s + j]
            for m in range(Mo):
                for j in range(depth):
                    eh[m, j] = eh[m, s + j]
            for r in range(R):
                for j in range(depth):
                    xh[r, j] = xh[r, s + j]
            ist[FILLED] = depth
        t0 = ist[FILLED]
        for i in range(rows):
            for c in range(n_i):
                zh[c, t0 + i] = p[done + i, c]
            for r in range(R):
                xh[r, t0 + i] = x[done + i, r]
        # u(n) = sum_k W_k x(n - k): the windows x(n-K+1) .. x(n) and W
        X = _windows(xh, t0 - K + 1, K, rows, work, across)
        if across:
            _product(WmT, X, uo, rows, True)
        else:
            _product(WmT.T, X, uo, rows, False)
        for i in range(rows):
            for a in range(A):
                v = uo[_at(i, a, A, rows, across)]
                zh[n_i + a, t0 + i] = v
                u_out[done + i, a] = v
        # e(n) = sum_j G_j p(n - j) + sum_j H_i,j u(n - j): the windows [p u](n-L+1) .. (n) and GH
        if ist[PACKED] != 0:  # GH's packed copy times the windows where they lie in the history
            gemm.windows_product(fe.GHp, Mo, zh, t0 - L + 1, L, rows, fe.pw, eo)
        else:
            _product(GH, _windows(zh, t0 - L + 1, L, rows, work, across), eo, rows, across)
        for i in range(rows):
            for m in range(Mo):
                v = eo[_at(i, m, Mo, rows, across)]
                eh[m, t0 + i] = v
                e_out[done + i, m] = v
        ist[FILLED] = t0 + rows
        ist[SINCE_UPDATE] += rows
        if adapt != 0:
            # f(n) = sum_j H_j^T e(n - J + 1 + j): the windows e(n-J+1) .. e(n) and Hm
            if ist[PACKED] != 0:
                gemm.windows_product(fe.Hmp, A, eh, t0 - J + 1, J, rows, fe.pw, fo)
            else:
                _product(Hm, _windows(eh, t0 - J + 1, J, rows, work, across), fo, rows, across)
            if ist[PRECONDITION] != 0:
                _precondition(fe, rows, across)
            # gradient sum_n f(n) x(n - J + 1 - D - k)^T, D the preconditioner's delay: f and the windows
            # x(n-J-D-K+2) .. x(n-J-D+1), as rows
            Xd = _windows(xh, t0 - J - ist[PRE_DELAY] - K + 2, K, rows, work, False)
            if across:
                np.dot(fo[:A * rows].reshape((A, rows)), Xd, GtT)
            else:
                np.dot(fo[:rows * A].reshape((rows, A)).T, Xd, GtT)
            for a in range(A):
                for q in range(K * R):
                    GamT[a, q] += GtT[a, q]
            ist[LEAK] += rows
        if ist[SINCE_UPDATE] >= B:  # the end of an update block: W <- gamma^n W - alpha sum of gradients
            if ist[LEAK] > 0:
                g = gamma ** ist[LEAK]
                step = GamT
                if ist[EQUALISE] != 0:  # (times Q, over the taps: GtT is free until the next gradient)
                    np.dot(GamT, fe.Q, GtT)
                    step = GtT
                elif ist[TONEWISE] != 0:
                    _tonewise(fe, ist[TONEWISE])
                    step = GtT
                for a in range(A):
                    for q in range(K * R):
                        WmT[a, q] = g * WmT[a, q] - alpha * step[a, q]
                        GamT[a, q] = 0.0
            ist[SINCE_UPDATE] = 0
            ist[LEAK] = 0
        done += rows


@njit(**_OPTS)
def _watchdog(u, e, k, outer, fe, state, settings):
    """The block's |e|^2 (per sample and mic) and |W|^2; the smoothed level updated. A controller that runs
    (ramping, adapting or frozen) with a NaN or Inf, |W| beyond its bound or the smoothed level risen far above
    its baseline diverges: W and its pending gradient are zeroed (the safe state), the reason kept. While
    adaptation is held, the level stays and the rise is not tested."""
    A = fe.WmT.shape[0]
    e_pow = 0.0
    for n in range(k):
        for m in range(outer):
            e_pow += e[n, m] * e[n, m]
    e_pow = e_pow / max(k * outer, 1)
    w_norm = 0.0
    for a in range(A):
        for q in range(fe.WmT.shape[1]):
            w_norm += float64(fe.WmT[a, q]) * float64(fe.WmT[a, q])
    bad = not np.isfinite(e_pow) or not np.isfinite(w_norm)
    for n in range(k):
        for a in range(A):
            if not np.isfinite(u[n, a]):
                bad = True
    held = state[HOLD] > 0.0  # W does not move: the estimate from an xrun's or a faulty input's samples is
    if k > 0 and not held:  # kept out of the smoothed level, and the error-rise test waits
        w = settings.smoothing
        state[LEVEL] = e_pow if state[LEVEL] == 0.0 else (1 - w) * state[LEVEL] + w * e_pow
    mode = int(state[MODE])
    if mode in (RAMPING, ADAPTING, FROZEN):
        reason = NO_REASON
        if bad:
            reason = REASON_NAN
        elif w_norm > settings.w_max * settings.w_max:
            reason = REASON_NORM
        elif not held and state[BASELINE] > 0.0 and state[LEVEL] > settings.error_rise * state[BASELINE]:
            reason = REASON_ERROR
        if reason != NO_REASON:
            state[MODE] = DIVERGED
            state[REASON] = reason
            for a in range(A):
                for q in range(fe.WmT.shape[1]):
                    fe.WmT[a, q] = 0.0
                    fe.GamT[a, q] = 0.0
            fe.ist[LEAK] = 0
    return e_pow, w_norm


@njit(**_OPTS)
def _ramp(u, x, k, io, state, settings):
    """The drives u times the output gain, which ramps in while the controller runs and fades out otherwise
    (a drive that is not finite plays as 0); the primary's broadband drive into u's last column. A reference
    input that is flat or dead fades the drives too, at once (u = W x from nothing; an acoustic reference's x,
    its feedback removed, is then the loudspeakers' own: -F u, a loop that can only grow); the main thread
    then holds control (control/basis.py)."""
    A = io.act_cols.shape[0]
    up = 1.0 / (settings.ramp_s * settings.rate_hz)  # per control sample
    down = 1.0 / (settings.fade_s * settings.rate_hz)
    cause = int(state[HOLD_CAUSE])
    no_reference = (io.ref_col >= 0 and state[HOLD] > 0.0 and int(state[HOLD_INPUT]) == io.ref_col
                    and (cause == HELD_FLAT or cause == HELD_LOW))
    for n in range(k):
        mode = int(state[MODE])
        if (mode == RAMPING or mode == ADAPTING or mode == FROZEN) and not no_reference:
            state[GAIN] = min(1.0, state[GAIN] + up)
            if mode == RAMPING and state[GAIN] >= 1.0:
                state[MODE] = ADAPTING
        else:
            state[GAIN] = max(0.0, state[GAIN] - down)
        g = state[GAIN]
        for a in range(A):
            v = u[n, a] * g
            u[n, a] = v if np.isfinite(v) else 0.0
        u[n, A] = settings.primary_level * x[n, 0] if io.ref_col == REF_NOISE else 0.0


@njit(**_OPTS)
def _record(rec, k, dec_out, sig, io):
    """The block's outer mics, estimate and reference into the recording: a ring (`position` counts every
    sample recorded; sample i is row i modulo its rows)."""
    out, pos = rec.signals, rec.position
    m_o = io.outer
    rows = out.shape[0]
    for n in range(k):
        r = pos[0] % rows
        for m in range(m_o):
            out[r, m] = dec_out[n, io.inner + m]
            out[r, m_o + m] = sig.e[n, m]
        out[r, 2 * m_o] = sig.x[n, 0]
        pos[0] += 1


@njit(**_OPTS)
def _limit(y, outdata, frames, act_cols, limit, peaks):
    """The interpolated drives `y` into the actuators' outputs, clipped to +-limit (not finite: 0); each
    actuator's peak into `peaks`, and the block's returned.

    Branch-free selects over each frame's row, and the peak as an elementwise max per actuator (a max reduction
    over floats does not vectorise without fast-math, which could drop the NaN test): on paper-config1's 302
    actuators 0.9 against 1.5 ms per 1280-frame block (medians in one process). Where the actuators' columns are
    consecutive (as a rig's usually are) each frame writes a slice, which LLVM vectorises, and a scatter
    otherwise: 0.07-0.10 against 0.39-0.53 ms (two runs of each in turn)."""
    A = act_cols.shape[0]
    for a in range(A):
        peaks[a] = 0.0
    c0 = act_cols[0] if A > 0 else 0
    run = True  # consecutive columns: a slice of each row, which LLVM vectorises (a scatter it does not)
    for a in range(A):
        run = run and act_cols[a] == c0 + a
    for i in range(frames):
        row = y[i]
        out = outdata[i, c0:c0 + A] if run else outdata[i]
        for a in range(A):
            v = row[a]
            w = v if v < limit else limit
            w = w if w > -limit else -limit
            w = w if v - v == 0.0 else 0.0  # NaN and +-Inf: v - v is NaN
            out[a if run else act_cols[a]] = w
            m = w if w >= 0.0 else -w
            peaks[a] = m if m > peaks[a] else peaks[a]
    peak = 0.0
    for a in range(A):
        peak = max(peak, peaks[a])
    return peak


@njit(**_OPTS)
def _primary(outdata, frames, y, io, tones, factor, state, settings):
    """The primary's drive, when anc-audio plays it: the level times the mean of the tones' sines,
    phase-continuous at the device rate (the generated reference's at the control rate), or the interpolated
    noise (the interpolator's last channel)."""
    if io.primary_col >= 0:
        if io.ref_col == REF_NOISE:
            A = io.act_cols.shape[0]
            for i in range(frames):
                outdata[i, io.primary_col] = y[i, A]
        else:
            T = tones.shape[0]
            for i in range(frames):
                acc = 0.0
                for t in range(T):
                    acc += np.sin(2.0 * np.pi * tones[t] / (settings.rate_hz * factor) * (state[DEVICE_INDEX] + i))
                outdata[i, io.primary_col] = settings.primary_level * acc / T
    state[DEVICE_INDEX] += frames


def block_types(t):
    """The numba types of :func:`process_block`'s stage arguments, paths and filters in precision `t`."""
    m, i = float64[:, ::1], int64[::1]
    dec = tuple_type(dsp.Decimation, h_rev=float32[::1], factor=int64, buf=float32[:, ::1], state=i, out=m,
                     work=float32[::1])
    itp = tuple_type(dsp.Interpolation, poly=m, factor=int64, hist=m, state=i, out=m, work=float64[::1])
    return dict(
        io=tuple_type(Ports, in_cols=i, act_cols=i, primary_col=int64, ref_col=int64, inner=int64, outer=int64),
        dec=dec, ref=tuple_type(Reference, noise=tuple_type(Noise, h=float64[::1], ring=float64[::1], rng=uint64[::1],
                                                            tones=float64[::1]),
                                feedback=tuple_type(Feedback, delay=i, h=m, hist=m, pos=i),
                                tracker=tuple_type(Tracker, state=float64[::1], lp=m, gains=float64[::1])),
        fe=felms_arrays_type(t),
        steer=tuple_type(Steering, state=float64[::1],
                         settings=tuple_type(Settings, **{f: float64 for f in Settings._fields})),
        itp=itp, sig=tuple_type(Signals, x=m, u=m, e=m), rec=tuple_type(Record, log=m, signals=m, position=i,
                                                                            peaks=float64[::1]),
        watch=tuple_type(Watch, inputs=m, floor=float64[::1], freeze=i, work=float32[:, ::1],
                         lockin_w=float64[::1], lockin=m, snapshots=float64[:, :, ::1], taken=i,
                         pred=tuple_type(Prediction, taps=float64[::1], lead=i, window=int64, hist=m, pos=i,
                                         y=float64[::1], pw=float64[::1], band=float64[::1], rings=m, sums=m,
                                         snapshots=float64[:, :, ::1])))


def _block_signature(t):
    a = block_types(t)
    return types.void(float32[:, :], float32[:, :], int64, a["io"], a["watch"], a["dec"], a["ref"], a["fe"],
                      a["steer"], a["itp"], a["sig"], a["rec"])


@njit([_block_signature(float64), _block_signature(float32)], **_OPTS)
def process_block(indata, outdata, xrun, io, watch, dec, ref, fe, steer, itp, sig, rec):
    """One stream block: everything between `indata` and `outdata`, in one call.

    The stages in order, each with its namedtuple: the inputs `io.in_cols`
    to the control rate (`dec`, :class:`~anc_audio.dsp.kernels.Decimation`)
    and watched for faults (`watch`), the
    reference (`ref`: from the input, its feedback removed, or generated), the FELMS (`fe`),
    safety (watchdog, ramp and fade, driven by the main thread through
    `steer`), the recording (`rec`), back to the device rate (`itp`,
    :class:`~anc_audio.dsp.kernels.Interpolation`), the output limit and the
    primary's drive. `sig` holds the block's control-rate signals. A nonzero
    `xrun` holds adaptation for ``settings.hold_samples``, like a fault of an
    input that the FELMS reads; the log's row ``state[BLOCKS]`` (modulo its rows:
    a ring the main thread drains) gets the block's summary. Every array is preallocated by
    :class:`~anc_audio.control.controller.Controller`; nothing here allocates.
    """
    state, settings = steer.state, steer.settings
    frames = indata.shape[0]
    A = io.act_cols.shape[0]
    # 1. the inputs to the control rate (inner, outer, reference), and watched
    k = dsp.decimate(indata, io.in_cols, dec.h_rev, dec.factor, dec.buf, dec.state, dec.out, dec.work)
    faulty = watch_inputs(dec, frames, k, io, watch, state, settings)
    # 2. reference and FELMS
    n0 = state[CONTROL_INDEX]
    reference(sig.x, k, dec.out, io, ref, state, settings)
    if xrun != 0:
        state[HOLD] = settings.hold_samples
        state[HOLD_CAUSE] = HELD_XRUN
    adapt = 1 if (int(state[MODE]) == ADAPTING and state[HOLD] <= 0.0) else 0
    felms(dec.out[:k, :io.inner], sig.x[:k], fe, state[ALPHA], state[GAMMA], adapt, sig.u[:k, :A], sig.e[:k])
    # 3. safety: watchdog, ramp and fade
    e_pow, w_norm = _watchdog(sig.u, sig.e, k, io.outer, fe, state, settings)
    _ramp(sig.u, sig.x, k, io, state, settings)
    feedback_push(ref.feedback, sig.u, k)
    if state[HOLD] > 0.0:
        state[HOLD] -= k
        if state[HOLD] <= 0.0:
            state[HOLD_CAUSE] = NOT_HELD
    _record(rec, k, dec.out, sig, io)
    lock_in(watch, k, dec.out, sig, io, n0, int(settings.lockin_samples))
    # 4. back to the device rate, limited; the primary
    dsp.interpolate(sig.u[:k], frames, itp.poly, itp.factor, itp.hist, itp.state, itp.out, itp.work)
    peak = _limit(itp.out, outdata, frames, io.act_cols, settings.output_limit, rec.peaks)
    _primary(outdata, frames, itp.out, io, ref.noise.tones, dec.factor, state, settings)
    # 5. the block's log row (adapting with adaptation held reads frozen)
    log = rec.log
    row = int(state[BLOCKS]) % log.shape[0]  # a ring too: block b is row b modulo its rows
    state[BLOCKS] += 1.0
    log[row, LOG_MODE] = FROZEN if (state[MODE] == ADAPTING and state[HOLD] > 0.0) else state[MODE]
    log[row, LOG_REASON] = state[REASON]
    log[row, LOG_E_POWER] = e_pow
    log[row, LOG_W_NORM2] = w_norm
    log[row, LOG_PEAK] = peak
    log[row, LOG_SAMPLES] = k
    log[row, LOG_XRUN] = xrun
    log[row, LOG_FAULTS] = faulty
