"""Compiled kernels of the controller (numba only; DESIGN.md sections 8 and 9).

:func:`felms` is the filtered-error LMS of the paper (section 2.3, eq. 8-10)
with the scattered-error estimator, one control sample at a time::

    u(n) = sum_k W_k x(n-k)
    e(n) = sum_j G_j p(n-j) + sum_j H_i,j u(n-j)          estimate of the scattered noise
    f(n) = sum_{j=0}^{J-1} H_j^T e(n-J+1+j)                adjoint (time-reversed, transposed) filtering
    W_k <- gamma W_k - alpha f(n) x(n-J+1-k)^T

:func:`process_block` is the whole per-block work that the stream callback
calls once: decimation of the inputs to the control rate, reference, FELMS,
safety (ramp, fade, watchdog), interpolation back to the device rate, the
output limit and the primary's drive. Every array is preallocated by
:class:`~anc_audio.control.controller.Controller`; nothing here allocates.

Histories are rings: row ``pos`` holds the newest sample, row ``pos - j``
(modulo the ring's length) the sample j steps older.
"""

import numpy as np
from numba import float32, float64, int64, njit, void

from ..dsp import kernels as dsp

_OPTS = dict(nogil=True, cache=True)  # never fastmath: it would hide a NaN from a diverging filter

# indices into the integer state
POS_P, POS_U, POS_X, POS_E = 0, 1, 2, 3

# controller states (the `mode` slot of the float state)
OFF, RAMPING, ADAPTING, FROZEN, DIVERGED, STOPPED = 0, 1, 2, 3, 4, 5
# why it diverged
NO_REASON, REASON_NAN, REASON_NORM, REASON_ERROR = 0, 1, 2, 3


@njit(void(float64[:, :], float64[:, :], float64[:, :, :], float64[:, :, :], float64[:, :, :], float64[:, :, :],
           float64[:, :], float64[:, :], float64[:, :], float64[:, :], int64[:], float64, float64, int64,
           float64[:, :], float64[:, :], float64[:]), **_OPTS)
def felms(p, x, G, H_i, H, W, p_hist, u_hist, x_hist, e_hist, pos, alpha, gamma, adapt, u_out, e_out, f):
    """Run the FELMS over the k control samples of `p` (k x N_i) and `x` (k x R).

    Shapes (lag first): G (L_g, M_o, N_i), H_i (L_i, M_o, A), H (J, M_o, A),
    W (K, A, R); rings p_hist (L_g, N_i), u_hist (L_i, A), x_hist (K + J - 1,
    R), e_hist (J, M_o); `pos` holds their newest rows. Writes u (k x A) and e
    (k x M_o); `f` is scratch of length A. With ``adapt == 0`` W stays as it is.
    """
    Lg, Mo, Ni = G.shape
    Li, _, A = H_i.shape
    J = H.shape[0]
    K, _, R = W.shape
    Lx = x_hist.shape[0]
    for n in range(p.shape[0]):
        ip = (pos[POS_P] + 1) % Lg
        ix = (pos[POS_X] + 1) % Lx
        iu = (pos[POS_U] + 1) % Li
        ie = (pos[POS_E] + 1) % J
        pos[POS_P], pos[POS_X], pos[POS_U], pos[POS_E] = ip, ix, iu, ie
        for c in range(Ni):
            p_hist[ip, c] = p[n, c]
        for r in range(R):
            x_hist[ix, r] = x[n, r]
        # u(n) = sum_k W_k x(n - k)
        for a in range(A):
            acc = 0.0
            for k in range(K):
                row = (ix - k) % Lx
                for r in range(R):
                    acc += W[k, a, r] * x_hist[row, r]
            u_hist[iu, a] = acc
            u_out[n, a] = acc
        # e(n) = sum_j G_j p(n - j) + sum_j H_i,j u(n - j)
        for m in range(Mo):
            acc = 0.0
            for j in range(Lg):
                row = (ip - j) % Lg
                for c in range(Ni):
                    acc += G[j, m, c] * p_hist[row, c]
            for j in range(Li):
                row = (iu - j) % Li
                for a in range(A):
                    acc += H_i[j, m, a] * u_hist[row, a]
            e_hist[ie, m] = acc
            e_out[n, m] = acc
        if adapt == 0:
            continue
        # f(n) = sum_j H_j^T e(n - J + 1 + j): the oldest e meets H_0
        for a in range(A):
            f[a] = 0.0
        for j in range(J):
            row = (ie - (J - 1 - j)) % J
            for m in range(Mo):
                ev = e_hist[row, m]
                for a in range(A):
                    f[a] += H[j, m, a] * ev
        # W_k <- gamma W_k - alpha f(n) x(n - J + 1 - k)^T
        for k in range(K):
            row = (ix - (J - 1) - k) % Lx
            for a in range(A):
                for r in range(R):
                    W[k, a, r] = gamma * W[k, a, r] - alpha * f[a] * x_hist[row, r]


@njit(void(float32[:, :], float32[:, :], int64[:], int64[:], int64, int64, int64,
           float64[:], int64, float64[:, :], int64[:], float64[:, :],
           float64[:, ::1], float64[:, ::1], int64[:], float64[:, :], float64[:, ::1], float64[:, ::1],
           float64[:, :, :], float64[:, :, :], float64[:, :, :], float64[:, :, :],
           float64[:, :], float64[:, :], float64[:, :], float64[:, :], int64[:], float64[:],
           float64[:, :], float64[:, :], float64[:, :], float64[:],
           float64[:], float64[:, :], int64, float64[:, :], int64[:]), **_OPTS)
def process_block(indata, outdata, in_cols, act_cols, primary_col, ref_col, xrun,
                  dec_h, factor, dec_buf, dec_state, dec_out,
                  int_poly, int_hist, int_state, int_out, int_work_z, int_work_y,
                  G, H_i, H, W, p_hist, u_hist, x_hist, e_hist, pos, f,
                  u_blk, e_blk, x_blk, fs, settings, log, log_row, rec, rec_pos):
    """One stream block: everything between `indata` and `outdata`, in one call.

    `in_cols` lists the device inputs decimated (inner mics, outer mics, then
    the reference if any); `act_cols` the actuator outputs; `primary_col` the
    primary's output (-1: none); `ref_col` the position of the reference in
    `in_cols` (-1: the reference is generated, a tone at f0). `fs` is the float
    state (see the controller), `settings` the constants. A row of `log` gets
    the block's summary.
    """
    frames = indata.shape[0]
    n_i = int(settings[0])
    m_o = int(settings[1])
    A = act_cols.shape[0]
    # 1. inputs to the control rate (inner, outer, reference)
    k = dsp.decimate(indata, in_cols, dec_h, factor, dec_buf, dec_state, dec_out)
    # 2. reference: the primary's electric drive, from the reference input or generated at f0
    w0 = 2.0 * np.pi * settings[2] / settings[3]  # rad per control sample
    for n in range(k):
        if ref_col >= 0:
            x_blk[n, 0] = dec_out[n, ref_col]
        else:
            x_blk[n, 0] = np.sin(w0 * fs[8])
        fs[8] += 1.0
    mode = int(fs[0])
    if xrun != 0:
        fs[6] = settings[10]  # control samples of frozen adaptation left
    adapt = 1 if (mode == ADAPTING and fs[6] <= 0.0) else 0
    felms(dec_out[:k, :n_i], x_blk[:k], G, H_i, H, W, p_hist, u_hist, x_hist, e_hist, pos,
          fs[1], fs[2], adapt, u_blk[:k], e_blk[:k], f)
    # 3. safety: watchdog, ramp and fade
    e_pow = 0.0
    for n in range(k):
        for m in range(m_o):
            e_pow += e_blk[n, m] * e_blk[n, m]
    e_pow = e_pow / max(k * m_o, 1)
    w_norm = 0.0
    for i in range(W.shape[0]):
        for a in range(W.shape[1]):
            for r in range(W.shape[2]):
                w_norm += W[i, a, r] * W[i, a, r]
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
            for i in range(W.shape[0]):  # reset W: the safe state
                for a in range(W.shape[1]):
                    for r in range(W.shape[2]):
                        W[i, a, r] = 0.0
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
    # 5. the primary, when anc-audio drives it: a tone at f0, phase-continuous at the device rate
    if primary_col >= 0:
        w1 = 2.0 * np.pi * settings[2] / (settings[3] * factor)
        for i in range(frames):
            outdata[i, primary_col] = settings[11] * np.sin(w1 * (fs[9] + i))
    fs[9] += frames
    # 6. the block's log row: mode, reason, |e|^2, |W|^2, output peak, control samples, xrun
    log[log_row, 0] = fs[0]
    log[log_row, 1] = fs[7]
    log[log_row, 2] = e_pow
    log[log_row, 3] = w_norm
    log[log_row, 4] = peak
    log[log_row, 5] = k
    log[log_row, 6] = xrun
