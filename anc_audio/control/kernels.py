"""Compiled kernels of the controller (numba only; docs/design.md sections 6 and 7).

:func:`felms` is the filtered-error LMS of the paper (section 2.3, eq. 8-10)
with the scattered-error estimator::

    u(n) = sum_k W_k x(n-k)
    e(n) = sum_j G_j p(n-j) + sum_j H_i,j u(n-j)          estimate of the scattered noise
    f(n) = sum_{j=0}^{J-1} H_j^T e(n-J+1+j)                adjoint (time-reversed, transposed) filtering
    W_k <- gamma W_k - alpha f(n) x(n-J+1-k)^T

with W changing once per update block of B control samples (B = 1: the
per-sample form), so that each product runs over a block's samples at once as
a matrix product (BLAS).

:func:`process_block` is the whole per-block work that the stream callback
calls once: decimation of the inputs to the control rate, reference, FELMS,
safety (ramp, fade, watchdog), interpolation back to the device rate, the
output limit and the primary's drive. Every array is preallocated by
:class:`~anc_audio.control.controller.Controller`; nothing here allocates.
Both compile for float64 and float32 paths and filters.
"""

import numpy as np
from numba import float32, float64, int64, njit, uint64, void

from ..dsp import kernels as dsp

_OPTS = dict(nogil=True, cache=True)  # never fastmath: it would hide a NaN from a diverging filter

# slots of the FELMS's integer state: history samples filled, samples since / adapted in the update block, window
# lengths of [p u], e and x, samples per update block, windows as columns (1) or rows (0)
FILLED, SINCE_UPDATE, LEAK, WIN_Z, WIN_E, TAPS_W, UPDATE, ACROSS = range(8)

# where the reference comes from, when not from an input (ref_col >= 0)
REF_TONE, REF_NOISE = -1, -2

# controller states (the `mode` slot of the float state)
OFF, RAMPING, ADAPTING, FROZEN, DIVERGED, STOPPED = 0, 1, 2, 3, 4, 5
# why it diverged
NO_REASON, REASON_NAN, REASON_NORM, REASON_ERROR = 0, 1, 2, 3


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


def _felms_signature(t):
    m, v = t[:, ::1], t[::1]
    return void(float64[:, :], float64[:, :], m, m, m, m, m, m, m, v, v, v, v, m, int64[::1], float64, float64,
                int64, float64[:, :], float64[:, :])


@njit([_felms_signature(float64), _felms_signature(float32)], **_OPTS)
def felms(p, x, GH, Hm, WmT, GamT, zh, eh, xh, work, uo, eo, fo, GtT, ist, alpha, gamma, adapt, u_out, e_out):
    """Run the FELMS over the k control samples of `p` (k x N_i) and `x` (k x R).

    W changes every ``ist[UPDATE]`` control samples (counted across calls, so
    any split of the signals gives the same result): u(n) uses the W of its
    update block, the gradient of the block's samples is summed and applied
    at its end (leakage gamma per sample). With an update every sample this
    is the per-sample FELMS above; longer update blocks turn every product
    into one matrix product over the block's samples (BLAS), the form that
    large rigs need. With ``adapt == 0`` W stays as it is.

    Layout (see :class:`~anc_audio.control.felms.Felms`, which builds it):
    the histories zh = [p | u] (N_i + A channels), eh (M_o) and xh (R) are
    channel-major (channels x time, oldest column first), sharing the fill
    count ``ist[FILLED]``; a window of L samples flattened channel by
    channel is one row (or column, ``ist[ACROSS]``) of a Toeplitz matrix, so
    that the windows of [p u] times GH are e, those of e times Hm are f and
    those of x times W are u. GH and Hm are stored transposed when
    ``ist[ACROSS]``: BLAS runs fastest that way for many samples per product,
    the other way for few. `work` is scratch for the windows, `uo`, `eo`,
    `fo` for the products (flat), GtT (A x K R) for the block's gradient.
    `u_out`, `e_out` get u and e in float64.
    """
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
        Z = _windows(zh, t0 - L + 1, L, rows, work, across)
        _product(GH, Z, eo, rows, across)
        for i in range(rows):
            for m in range(Mo):
                v = eo[_at(i, m, Mo, rows, across)]
                eh[m, t0 + i] = v
                e_out[done + i, m] = v
        ist[FILLED] = t0 + rows
        ist[SINCE_UPDATE] += rows
        if adapt != 0:
            # f(n) = sum_j H_j^T e(n - J + 1 + j): the windows e(n-J+1) .. e(n) and Hm
            Ew = _windows(eh, t0 - J + 1, J, rows, work, across)
            _product(Hm, Ew, fo, rows, across)
            # gradient sum_n f(n) x(n - J + 1 - k)^T: f and the windows x(n-J-K+2) .. x(n-J+1), as rows
            Xd = _windows(xh, t0 - J - K + 2, K, rows, work, False)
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
                for a in range(A):
                    for q in range(K * R):
                        WmT[a, q] = g * WmT[a, q] - alpha * GamT[a, q]
                        GamT[a, q] = 0.0
            ist[SINCE_UPDATE] = 0
            ist[LEAK] = 0
        done += rows


@njit(float64(uint64[::1]), **_OPTS)
def _uniform(rng):
    """Uniform in [0, 1) from the xorshift64* state ``rng[0]``."""
    s = rng[0]
    s ^= s >> np.uint64(12)
    s ^= s << np.uint64(25)
    s ^= s >> np.uint64(27)
    rng[0] = s
    return ((s * np.uint64(2685821657736338717)) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(float64(uint64[::1]), **_OPTS)
def gaussian(rng):
    """A standard normal sample from the xorshift64* generator whose state is ``rng[0]`` (Box-Muller)."""
    u1 = _uniform(rng)
    u2 = _uniform(rng)
    return np.sqrt(-2.0 * np.log(1.0 - u1)) * np.cos(2.0 * np.pi * u2)


def _block_signature(t):
    m, v = t[:, ::1], t[::1]
    return void(float32[:, :], float32[:, :], int64[:], int64[:], int64, int64, int64,
                float32[::1], int64, float32[:, ::1], int64[:], float64[:, ::1], float32[::1],
                float64[:, ::1], float64[:, ::1], int64[:], float64[:, :], float64[::1], float64[::1],
                m, m, m, m, m, m, m, v, v, v, v, m, int64[::1],
                float64[::1], float64[::1], uint64[::1],
                float64[:, :], float64[:, :], float64[:, :], float64[:],
                float64[:], float64[:, :], int64, float64[:, :], int64[:])


@njit([_block_signature(float64), _block_signature(float32)], **_OPTS)
def process_block(indata, outdata, in_cols, act_cols, primary_col, ref_col, xrun,
                  dec_h, factor, dec_buf, dec_state, dec_out, dec_work,
                  int_poly, int_hist, int_state, int_out, int_work_z, int_work_y,
                  GH, Hm, WmT, GamT, zh, eh, xh, work, uo, eo, fo, GtT, ist,
                  noise_h, noise_buf, rng,
                  u_blk, e_blk, x_blk, fs, settings, log, log_row, rec, rec_pos):
    """One stream block: everything between `indata` and `outdata`, in one call.

    `in_cols` lists the device inputs decimated (inner mics, outer mics, then
    the reference if any); `act_cols` the actuator outputs; `primary_col` the
    primary's output (-1: none); `ref_col` the position of the reference in
    `in_cols`, or REF_TONE (a tone at f0, generated) or REF_NOISE (band-limited
    noise generated at the control rate: white noise from `rng` through the FIR
    `noise_h`, whose doubled ring is `noise_buf`; it reaches the primary's
    output through the interpolator's last channel). The FELMS's arrays come
    from :class:`~anc_audio.control.felms.Felms`. `fs` is the float state (see
    the controller), `settings` the constants. A row of `log` gets the block's
    summary.
    """
    frames = indata.shape[0]
    n_i = int(settings[0])
    m_o = int(settings[1])
    A = act_cols.shape[0]
    # 1. inputs to the control rate (inner, outer, reference)
    k = dsp.decimate(indata, in_cols, dec_h, factor, dec_buf, dec_state, dec_out, dec_work)
    # 2. reference: the primary's electric drive, from the reference input or generated
    w0 = 2.0 * np.pi * settings[2] / settings[3]  # rad per control sample
    M = noise_h.shape[0]
    for n in range(k):
        if ref_col >= 0:
            x_blk[n, 0] = dec_out[n, ref_col]
        elif ref_col == REF_TONE:
            x_blk[n, 0] = np.sin(w0 * fs[8])
        else:
            q = int(rng[1]) + 1
            if q == M:
                q = 0
            rng[1] = q
            v = gaussian(rng)
            noise_buf[q] = v
            noise_buf[q + M] = v
            acc = 0.0
            for j in range(M):  # newest at q + M
                acc += noise_h[j] * noise_buf[q + M - j]
            x_blk[n, 0] = min(1.0, max(-1.0, acc))
        fs[8] += 1.0
    mode = int(fs[0])
    if xrun != 0:
        fs[6] = settings[10]  # control samples of frozen adaptation left
    adapt = 1 if (mode == ADAPTING and fs[6] <= 0.0) else 0
    felms(dec_out[:k, :n_i], x_blk[:k], GH, Hm, WmT, GamT, zh, eh, xh, work, uo, eo, fo, GtT, ist,
          fs[1], fs[2], adapt, u_blk[:k, :A], e_blk[:k])
    # 3. safety: watchdog, ramp and fade
    e_pow = 0.0
    for n in range(k):
        for m in range(m_o):
            e_pow += e_blk[n, m] * e_blk[n, m]
    e_pow = e_pow / max(k * m_o, 1)
    w_norm = 0.0
    for a in range(A):
        for q in range(WmT.shape[1]):
            w_norm += float64(WmT[a, q]) * float64(WmT[a, q])
    bad = not np.isfinite(e_pow) or not np.isfinite(w_norm)
    for n in range(k):
        for a in range(A):
            if not np.isfinite(u_blk[n, a]):
                bad = True
    if k > 0:
        smooth = settings[9]
        fs[5] = e_pow if fs[5] == 0.0 else (1 - smooth) * fs[5] + smooth * e_pow
    reason = NO_REASON
    if mode in (RAMPING, ADAPTING, FROZEN):
        if bad:
            reason = REASON_NAN
        elif w_norm > settings[6] * settings[6]:
            reason = REASON_NORM
        elif fs[4] > 0.0 and fs[5] > settings[7] * fs[4]:
            reason = REASON_ERROR
        if reason != NO_REASON:
            fs[0] = DIVERGED
            fs[7] = reason
            mode = DIVERGED
            for a in range(A):  # reset W and its pending gradient: the safe state
                for q in range(WmT.shape[1]):
                    WmT[a, q] = 0.0
                    GamT[a, q] = 0.0
            ist[LEAK] = 0
    up = 1.0 / (settings[4] * settings[3])  # ramp-in per control sample
    down = 1.0 / (settings[5] * settings[3])  # fade-out per control sample
    for n in range(k):
        if mode == RAMPING or mode == ADAPTING or mode == FROZEN:
            fs[3] = min(1.0, fs[3] + up)
            if mode == RAMPING and fs[3] >= 1.0:
                fs[0] = ADAPTING
                mode = ADAPTING
        else:
            fs[3] = max(0.0, fs[3] - down)
        g = fs[3]
        for a in range(A):
            v = u_blk[n, a] * g
            u_blk[n, a] = v if np.isfinite(v) else 0.0
        u_blk[n, A] = settings[11] * x_blk[n, 0] if ref_col == REF_NOISE else 0.0  # the primary's drive
    if fs[6] > 0.0:
        fs[6] -= k
    for n in range(k):
        r = rec_pos[0]
        if r < rec.shape[0]:
            for m in range(m_o):
                rec[r, m] = dec_out[n, n_i + m]
                rec[r, m_o + m] = e_blk[n, m]
            rec[r, 2 * m_o] = x_blk[n, 0]
            rec_pos[0] = r + 1
    # 4. back to the device rate, limited
    dsp.interpolate(u_blk[:k], int_poly, factor, int_hist, int_state, int_out, frames, int_work_z, int_work_y)
    limit = settings[8]
    peak = 0.0
    for i in range(frames):
        for a in range(A):
            v = int_out[i, a]
            if not np.isfinite(v):
                v = 0.0
            elif v > limit:
                v = limit
            elif v < -limit:
                v = -limit
            outdata[i, act_cols[a]] = v
            if abs(v) > peak:
                peak = abs(v)
    # 5. the primary, when anc-audio drives it: a tone at f0, phase-continuous at the device rate, or the
    # interpolated noise
    if primary_col >= 0:
        if ref_col == REF_NOISE:
            for i in range(frames):
                outdata[i, primary_col] = int_out[i, A]
        else:
            w1 = 2.0 * np.pi * settings[2] / (settings[3] * factor)
            for i in range(frames):
                outdata[i, primary_col] = settings[11] * np.sin(w1 * (fs[9] + i))
    fs[9] += frames
    # 6. the block's log row: mode (adapting with adaptation held after an xrun reads frozen), reason, |e|^2,
    # |W|^2, output peak, control samples, xrun
    log[log_row, 0] = FROZEN if (fs[0] == ADAPTING and fs[6] > 0.0) else fs[0]
    log[log_row, 1] = fs[7]
    log[log_row, 2] = e_pow
    log[log_row, 3] = w_norm
    log[log_row, 4] = peak
    log[log_row, 5] = k
    log[log_row, 6] = xrun
