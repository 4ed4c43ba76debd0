"""Compiled multirate kernels: stateful polyphase decimation and interpolation.

Numba functions on arrays and scalars only, with explicit signatures; the
classes in :mod:`anc_audio.dsp.multirate` validate, design the filters and
preallocate. Every call continues exactly where the previous one stopped, so
any split of a signal into blocks gives the same output (``tests/naive.py``
holds the plain NumPy references).

State: ``state[1]`` is the phase, the global high-rate sample index modulo
the factor, in both. Both keep linear histories (oldest row first, ``state[0]``
rows filled, moved to the top when full): the decimator of high-rate samples,
the interpolator of low-rate samples. :class:`Decimation` and
:class:`Interpolation` name each kernel's state in the order the kernel takes
it, so that a caller passes it whole (``decimate(x, cols, *state)``).
"""

from collections import namedtuple

import numpy as np
from numba import float32, float64, int64, njit

Decimation = namedtuple("Decimation", "h_rev factor buf state out work")
Decimation.__doc__ = "The arguments of :func:`decimate` after its input and columns."
Interpolation = namedtuple("Interpolation", "poly factor hist state out work")
Interpolation.__doc__ = "The arguments of :func:`interpolate` after its input and frame count."

_OPTS = dict(nogil=True, cache=True)  # never fastmath: it would hide a NaN from a diverging filter
DECIMATE_GROUP = 16  # outputs per matrix product in decimate


@njit(int64(float32[:, :], int64[:], float32[::1], int64, float32[:, ::1], int64[:], float64[:, ::1],
            float32[::1]), **_OPTS)
def decimate(x, cols, h_rev, factor, buf, state, y, work):
    """Filter columns `cols` of `x` (frames x channels) with h and keep every `factor`-th sample.

    An output is produced at every high-rate index n with n % factor == 0:
    ``y[m, c] = sum_k h[k] x[n - k, cols[c]]``. Writes the outputs to the first
    rows of `y` and returns how many there are.

    `buf` is a linear history (rows: samples, oldest first; the first
    ``state[0]`` filled, at least N - 1; when a block does not fit, its last
    N - 1 rows move to the top). Every DECIMATE_GROUP outputs are one matrix
    product (BLAS): a banded matrix, built in `work` with the time-reversed
    filter ``h_rev`` in row m where output m's window ends, times the span of
    rows the group covers. The history and the product are in float32, the
    precision of the samples (the sums differ from float64 ones by about
    1e-7 of the signal); the outputs are float64.
    """
    n_taps = h_rev.shape[0]
    frames = x.shape[0]
    filled = state[0]
    phase = state[1]
    if filled + frames > buf.shape[0]:
        for r in range(n_taps - 1):
            for c in range(cols.shape[0]):
                buf[r, c] = buf[filled - n_taps + 1 + r, c]
        filled = n_taps - 1
    C = cols.shape[0]
    c0 = cols[0] if C > 0 else 0
    run = C > 0 and cols[C - 1] - c0 == C - 1  # consecutive columns (ascending, each once): copy slices
    for c in range(1, C):
        run = run and cols[c] == c0 + c
    for i in range(frames):
        if run:
            buf[filled + i, :C] = x[i, c0:c0 + C]
        else:
            for c in range(C):
                buf[filled + i, c] = x[i, cols[c]]
    first = (factor - phase) % factor  # frame of the block's first output
    count = 0 if first >= frames else (frames - 1 - first) // factor + 1
    for m0 in range(0, count, DECIMATE_GROUP):  # a group of outputs per product: the band stays dense
        m1 = min(m0 + DECIMATE_GROUP, count)
        last = first + (m1 - 1) * factor  # frame of the group's newest output
        span = (m1 - 1 - m0) * factor + n_taps
        top = filled + last  # its buffer row
        g = m1 - m0
        T = work[:g * span].reshape((g, span))
        for m in range(m0, m1):
            end = first + m * factor - last + span  # output m's window ends before this column
            for j in range(span):
                T[m - m0, j] = 0.0
            for j in range(n_taps):
                T[m - m0, end - n_taps + j] = h_rev[j]
        Y = work[g * span:g * span + g * cols.shape[0]].reshape((g, cols.shape[0]))
        np.dot(T, buf[top + 1 - span:top + 1], Y)
        for m in range(g):
            for c in range(cols.shape[0]):
                y[m0 + m, c] = Y[m, c]
    state[0] = filled + frames
    state[1] = (phase + frames) % factor
    return count


@njit(int64(float64[:, :], int64, float64[:, ::1], int64, float64[:, ::1], int64[:], float64[:, ::1], float64[::1]),
      **_OPTS)
def interpolate(z, frames, poly, factor, hist, state, y, work):
    """Raise `z` (low-rate samples x channels) by `factor` into the first `frames` rows of `y`.

    ``poly[p, J - 1 - j] = factor * g[p + j * factor]`` is the polyphase form of
    the interpolation filter g, each phase's taps oldest first. A low-rate
    sample is taken from `z` at every high-rate index n with n % factor == 0
    and used at once: ``y[n] = sum_j poly[n % factor, J - 1 - j] z[n // factor - j]``.
    The `factor` frames of one low-rate sample are one matrix product (BLAS):
    `poly` times the J rows of the history that end at that sample (contiguous,
    oldest first), straight into those rows of `y`; the frames of a sample
    that the block splits go through `work` (factor x channels). (One product
    over the whole block needed the history copied into a Hankel matrix and
    the product copied into `y`: on paper-config1's 303 channels 1.7 against
    1.1 ms per 1280-frame block, medians in one process.) Returns the number of rows of `z`
    consumed.

    State: `hist` is a linear history (rows: low-rate samples, oldest first;
    the first ``state[0]`` rows are filled, at least J = poly.shape[1]);
    ``state[1]`` is the phase.
    """
    n_poly = poly.shape[1]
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
    m = filled if phase == 0 else filled - 1  # the low-rate sample current at the block's first frame
    i, p = 0, phase
    while i < frames:
        n = min(factor - p, frames - i)  # frames of sample m in this block, from its phase p
        window = hist[m + 1 - n_poly:m + 1]
        if n == factor:
            np.dot(poly, window, y[i:i + factor])
        else:
            part = work[:factor * channels].reshape((factor, channels))
            np.dot(poly, window, part)
            for r in range(n):
                for c in range(channels):
                    y[i + r, c] = part[p + r, c]
        i += n
        m += 1
        p = 0
    state[0] = filled + count
    state[1] = (phase + frames) % factor
    return count
