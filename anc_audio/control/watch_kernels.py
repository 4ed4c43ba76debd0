"""Compiled stages of the block kernel that watch the inputs: their faults (from the raw samples the decimator
copied), the lock-in sums at the health's frequencies and the mics predicted over the band (docs/design.md
section 8). Called by :func:`anc_audio.control.kernels.process_block`; numba only."""

import numpy as np
from numba import float64, njit

from ..dsp import gemm
from .slots import (
    HOLD, DEVICE_INDEX, HOLD_CAUSE, HOLD_INPUT, NOT_HELD, HELD_CLIPPING, HELD_FLAT, HELD_LOW,
    IN_LAST, IN_FLAT, IN_CLIP_FROM, IN_CLIP_LAST, IN_LOW_FROM, IN_POWER, IN_OK_FROM)

_OPTS = dict(nogil=True, cache=True)  # never fastmath: it would hide a NaN from a diverging filter


@njit(**_OPTS)
def _extremes(raw, frames, n, hi, lo):
    """Each column's largest and smallest sample of the first `frames` rows of `raw` into `hi` and `lo` (a NaN
    is passed over). Two rows at a time: their elementwise max and min, then one select per column into `hi`
    and `lo`; one row at a time the compiler turns the select into a masked store (slow on AMD's cores: on
    paper-config1's 379 inputs 0.90 against 0.28 ms per 1280-frame block, medians in one process)."""
    for i in range(0, frames - 1, 2):
        r0, r1 = raw[i], raw[i + 1]
        for c in range(n):
            a, b = r0[c], r1[c]
            big = a if a > b else b  # a NaN in a: b; in b: NaN, which the select below passes over
            small = a if a < b else b
            h, low = hi[c], lo[c]
            hi[c] = big if big > h else h
            lo[c] = small if small < low else low
    if frames % 2 == 1:
        row = raw[frames - 1]
        for c in range(n):
            v = row[c]
            h, low = hi[c], lo[c]
            hi[c] = v if v > h else h
            lo[c] = v if v < low else low


@njit(**_OPTS)
def watch_inputs(dec, frames, k, io, watch, state, settings):
    """Every used input's faults: clipped (a sample at or beyond `clip_level`), flat (the same sample repeated
    for `flat_frames`: dead at zero, stuck elsewhere) or far below its expected level (every block for
    `low_frames` under its floor). A fault of an input that the FELMS reads holds adaptation (and its cause is
    kept). Returns how many inputs are faulty in this block.

    It reads the block's raw samples where the decimator has just copied them (its history, rows of the inputs
    side by side: one pass of two comparisons per sample over contiguous rows), and the level from the k
    decimated samples (the level that the calibration's FRFs predict is the one in the control band)."""
    n = io.in_cols.shape[0]
    st, hi, lo = watch.inputs, watch.work[0], watch.work[1]
    end = dec.state[0]
    raw = dec.buf[end - frames:end]
    t0 = state[DEVICE_INDEX]  # device frame of the block's first sample
    for c in range(n):
        hi[c] = -np.inf
        lo[c] = np.inf
    _extremes(raw, frames, n, hi, lo)
    faulty = 0
    if frames == 0:
        return faulty
    for c in range(n):
        newest = float64(raw[frames - 1, c])
        if hi[c] == lo[c]:  # the whole block one value: the run goes on, or starts with the block
            st[c, IN_FLAT] = st[c, IN_FLAT] + frames if newest == st[c, IN_LAST] else frames - 1.0
        else:
            j = frames - 2
            while j >= 0 and float64(raw[j, c]) == newest:
                j -= 1
            st[c, IN_FLAT] = frames - 2.0 - j
        st[c, IN_LAST] = newest
        clipped = hi[c] >= settings.clip_level or lo[c] <= -settings.clip_level
        if clipped:  # (rare) where in the block
            first, last = -1, -1
            for i in range(frames):
                if abs(float64(raw[i, c])) >= settings.clip_level:
                    if first < 0:
                        first = i
                    last = i
            if st[c, IN_CLIP_LAST] < 0 or t0 + first - st[c, IN_CLIP_LAST] > settings.clip_gap_frames:
                st[c, IN_CLIP_FROM] = t0 + first
            st[c, IN_CLIP_LAST] = t0 + last
        if k > 0:
            ss = 0.0
            for m in range(k):
                ss += dec.out[m, c] * dec.out[m, c]
            st[c, IN_POWER] = ss / k
            if watch.floor[c] > 0.0 and st[c, IN_POWER] < watch.floor[c]:
                if st[c, IN_LOW_FROM] < 0:
                    st[c, IN_LOW_FROM] = t0
            else:
                st[c, IN_LOW_FROM] = -1.0
        cause = NOT_HELD
        if clipped:
            cause = HELD_CLIPPING
        elif st[c, IN_FLAT] >= settings.flat_frames:
            cause = HELD_FLAT
        elif st[c, IN_LOW_FROM] >= 0 and t0 + frames - st[c, IN_LOW_FROM] >= settings.low_frames:
            cause = HELD_LOW
        if cause == NOT_HELD:
            if st[c, IN_OK_FROM] < 0:
                st[c, IN_OK_FROM] = t0
        else:
            st[c, IN_OK_FROM] = -1.0
            faulty += 1
            if watch.freeze[c] != 0:
                state[HOLD] = settings.hold_samples
                state[HOLD_CAUSE] = cause
                state[HOLD_INPUT] = c
    return faulty


@njit(**_OPTS)
def lock_in(watch, k, dec_out, sig, io, n0, window):
    """Add the block's k control samples of every input, drive and the reference, times exp(-j w n) for every
    lock-in frequency w of ``watch.lockin_w`` (n from `n0`, the block's first control sample), to the running
    sums, and each mic's residual against its prediction (:func:`predict`) to ``watch.pred.sums``; copy both to
    the next snapshot after every `window` control samples of the stream."""
    acc = watch.lockin
    n_in = io.in_cols.shape[0]
    A = io.act_cols.shape[0]
    ring = watch.snapshots.shape[0]
    pred = watch.pred
    if pred.window > 0:
        predict(pred, k, sig.u, sig.x, A)
    for n in range(k):
        for q in range(watch.lockin_w.shape[0]):
            ph = watch.lockin_w[q] * (n0 + n)
            c, s = np.cos(ph), -np.sin(ph)
            re, im = 2 * q, 2 * q + 1
            for i in range(n_in):
                v = dec_out[n, i]
                acc[i, re] += v * c
                acc[i, im] += v * s
            for a in range(A):
                v = sig.u[n, a]
                acc[n_in + a, re] += v * c
                acc[n_in + a, im] += v * s
            v = sig.x[n, 0]
            acc[n_in + A, re] += v * c
            acc[n_in + A, im] += v * s
        if pred.window > 0:
            residuals(pred, dec_out[n], n, k)
        if (int(n0) + n + 1) % window == 0:
            slot = watch.taken[0] % ring
            for i in range(acc.shape[0]):
                for q in range(acc.shape[1]):
                    watch.snapshots[slot, i, q] = acc[i, q]
            for m in range(pred.sums.shape[0]):
                pred.snapshots[slot, m, 0] = pred.sums[m, 0]
                pred.snapshots[slot, m, 1] = pred.sums[m, 1]
            watch.taken[0] += 1


@njit(**_OPTS)
def predict(pred, k, u, x, A):
    """The block's k control samples of the sources (the A drives `u`, the reference x[:, 0]) into the history,
    and every mic predicted from them for each sample into ``pred.y`` (mic m, sample n at m k + n): one product
    of the packed FIRs with the history's windows where they lie (:func:`anc_audio.dsp.gemm.windows_product`;
    a sum per mic and sample of sources x window multiply-adds had waited on the multiply-add's latency at every
    tap: most of active-wall-broadband's callback)."""
    hist, lead, L = pred.hist, pred.lead, pred.window
    S = hist.shape[0]
    ahead = 0
    for s in range(S):
        ahead = max(ahead, lead[s])
    t0 = pred.pos[0]
    if t0 + k + ahead > hist.shape[1]:  # keep the columns the next windows read, at the start
        s0 = t0 - (L - 1)
        for s in range(S):
            for c in range(L - 1 + ahead):
                hist[s, c] = hist[s, s0 + c]
        t0 = L - 1
    for i in range(k):
        for s in range(S):
            hist[s, t0 + i + lead[s]] = u[i, s] if s < A else x[i, 0]
    gemm.windows_product(pred.taps, pred.sums.shape[0], hist, t0 - L + 1, L, k, pred.pw, pred.y)
    pred.pos[0] = t0 + k


@njit(**_OPTS)
def residuals(pred, mics, n, k):
    """Sample n of the block's k: each mic's residual against its prediction (the measured `mics` less
    ``pred.y``) and the prediction through the band-pass ``pred.band``, their squares added to ``pred.sums``."""
    M = pred.sums.shape[0]
    for m in range(M):
        y = pred.y[m * k + n]
        r = mics[m] - y
        if pred.band.shape[0] > 0:
            r, y = _band(pred, m, r, y, M)
        pred.sums[m, 0] += r * r
        pred.sums[m, 1] += y * y


@njit(**_OPTS)
def _band(pred, m, r, y, mics):
    """Mic m's residual `r` and prediction `y` into their rings, both returned through the band-pass (the ring
    position advances after the last mic)."""
    b, rings = pred.band, pred.rings
    Lb = b.shape[0]
    q = (pred.pos[1] + 1) % Lb
    rings[m, q] = r
    rings[m, q + Lb] = r
    rings[mics + m, q] = y
    rings[mics + m, q + Lb] = y
    rb, yb = 0.0, 0.0
    for i in range(Lb):  # the band's taps from the newest sample back (a linear-phase filter: any order)
        rb += b[i] * rings[m, q + Lb - i]
        yb += b[i] * rings[mics + m, q + Lb - i]
    if m == mics - 1:
        pred.pos[1] = q
    return rb, yb
