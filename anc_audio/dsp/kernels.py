"""Compiled multirate kernels: stateful polyphase decimation and interpolation.

Numba functions on arrays and scalars only, with explicit signatures; the
classes in :mod:`anc_audio.dsp.multirate` validate, design the filters and
preallocate. Every call continues exactly where the previous one stopped, so
any split of a signal into blocks gives the same output (``tests/naive.py``
holds the plain NumPy references).

State: ``state[1]`` is the phase, the global high-rate sample index modulo
the factor, in both. The decimator keeps a 2N x channels "doubled" ring buffer
(each sample is written at rows ``pos = state[0]`` and ``pos + N``, so that the
latest N samples are always contiguous); the interpolator a linear history of
low-rate samples (see :func:`interpolate`).
"""

import numpy as np
from numba import float32, float64, int64, njit

_OPTS = dict(nogil=True, cache=True)  # never fastmath: it would hide a NaN from a diverging filter


@njit(int64(float32[:, :], int64[:], float64[:], int64, float64[:, :], int64[:], float64[:, :]), **_OPTS)
def decimate(x, cols, h, factor, buf, state, y):
    """Filter columns `cols` of `x` (frames x channels) with `h` and keep every `factor`-th sample.

    An output is produced at every high-rate index n with n % factor == 0:
    ``y[m, c] = sum_k h[k] x[n - k, cols[c]]``. Writes the outputs to the first
    rows of `y` and returns how many there are.
    """
    n_taps = h.shape[0]
    pos = state[0]
    phase = state[1]
    count = 0
    for i in range(x.shape[0]):
        pos += 1
        if pos == n_taps:
            pos = 0
        for c in range(cols.shape[0]):
            v = float64(x[i, cols[c]])
            buf[pos, c] = v
            buf[pos + n_taps, c] = v
        if phase == 0:
            # newest sample at row pos + n_taps, oldest at pos + 1
            top = pos + n_taps
            for c in range(cols.shape[0]):
                y[count, c] = 0.0
            for k in range(n_taps):
                hk = h[k]
                for c in range(cols.shape[0]):
                    y[count, c] += hk * buf[top - k, c]
            count += 1
        phase += 1
        if phase == factor:
            phase = 0
    state[0] = pos
    state[1] = phase
    return count


@njit(int64(float64[:, :], float64[:, ::1], int64, float64[:, ::1], int64[:], float64[:, :], int64, float64[:, ::1],
            float64[:, ::1]), **_OPTS)
def interpolate(z, poly_t, factor, hist, state, y, frames, work_z, work_y):
    """Raise `z` (low-rate samples x channels) by `factor` into the first `frames` rows of `y`.

    ``poly_t[j, p] = factor * g[p + j * factor]`` is the polyphase form of the
    interpolation filter g. A low-rate sample is taken from `z` at every
    high-rate index n with n % factor == 0 and used at once:
    ``y[n] = sum_j poly_t[j, n % factor] z[n // factor - j]``. All the phases of
    the block come from one matrix product (BLAS), the Hankel rows of the
    low-rate history times `poly_t`. Returns the number of rows of `z` consumed.

    State: `hist` is a linear history (rows: low-rate samples, oldest first;
    the first ``state[0]`` rows are filled, at least J = poly_t.shape[0]);
    ``state[1]`` is the phase. `work_z` ((M C) x J) and `work_y` ((M C) x
    factor) are scratch space for the M low-rate samples a block touches.
    """
    n_poly = poly_t.shape[0]
    channels = hist.shape[1]
    filled = state[0]
    phase = state[1]
    first_new = (factor - phase) % factor
    count = 0 if first_new >= frames else (frames - 1 - first_new) // factor + 1
    if filled + count > hist.shape[0]:
        for r in range(n_poly):
            for c in range(channels):
                hist[r, c] = hist[filled - n_poly + r, c]
        filled = n_poly
    for r in range(count):
        for c in range(channels):
            hist[filled + r, c] = z[r, c]
    m0 = filled if phase == 0 else filled - 1  # the low-rate sample current at the block's first frame
    m_count = filled + count - m0
    for m in range(m_count):
        for c in range(channels):
            row = m * channels + c
            for j in range(n_poly):
                work_z[row, j] = hist[m0 + m - j, c]
    rows = m_count * channels
    np.dot(work_z[:rows], poly_t, work_y[:rows])
    for i in range(frames):
        q = phase + i
        m = q // factor
        p = q - m * factor
        for c in range(channels):
            y[i, c] = work_y[m * channels + c, p]
    state[0] = filled + count
    state[1] = (phase + frames) % factor
    return count
