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

from . import gemm

Decimation = namedtuple("Decimation", "h_rev factor buf state out work")
Decimation.__doc__ = "The arguments of :func:`decimate` after its input and columns."
Interpolation = namedtuple("Interpolation", "poly factor hist state out work")
Interpolation.__doc__ = "The arguments of :func:`interpolate` after its input and frame count."

_OPTS = dict(nogil=True, cache=True)  # never fastmath: it would hide a NaN from a diverging filter


@njit(int64(float32[:, :], int64[:], float32[::1], int64, float32[:, ::1], int64[:], float64[:, ::1],
            float32[::1]), **_OPTS)
def decimate(x, cols, h_rev, factor, buf, state, y, work):
    """Filter columns `cols` of `x` (frames x channels) with h and keep every `factor`-th sample.

    An output is produced at every high-rate index n with n % factor == 0:
    ``y[m, c] = sum_k h[k] x[n - k, cols[c]]``. Writes the outputs to the first
    rows of `y` and returns how many there are.

    `buf` is a linear history (rows: samples, oldest first; the first
    ``state[0]`` filled, at least N - 1; when a block does not fit, its last
    N - 1 rows move to the top), with a row more than it holds, never
    written: the tile reads past its last column. Each output is one
    weighted sum of the N rows of its window
    (:func:`anc_audio.dsp.gemm.weighted_windows`: the channels in the vector
    lanes, a few outputs at once, their sums in registers while the rows
    stream past; `h_rev` holds the taps reversed with (WINDOWS_NC - 1)
    factor zeros on either side, `work` the outputs' sums, the channels
    rounded up to the tile's panel).
    (Before: each row added, times its tap, to the sums of every output
    whose window holds it, the sums loaded and stored at every tap: on
    paper-config1's 379 inputs 0.84 ms per 1280-frame block against 0.35-0.43
    now, medians of two runs of each in turn; before that banded matrix
    products through BLAS, 1.21 ms.) A NaN or Inf sample reaches the outputs
    of up to WINDOWS_NC - 1 windows beyond those that hold it (zero taps
    times it: NaN), in its channel only. The history
    and the sums are in float32, the precision of the samples (they differ
    from float64 ones by about 1e-7 of the signal); the outputs are float64.
    """
    n_taps = h_rev.shape[0] - 2 * (gemm.WINDOWS_NC - 1) * factor  # (h_rev: zeros on either side)
    frames = x.shape[0]
    filled = state[0]
    phase = state[1]
    C = cols.shape[0]
    if filled + frames > buf.shape[0] - 1:
        for r in range(n_taps - 1):
            for c in range(C):
                buf[r, c] = buf[filled - n_taps + 1 + r, c]
        filled = n_taps - 1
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
    newest = filled + first  # buffer row of the first output's newest sample; output m's is factor m later
    if C > 0:
        gemm.weighted_windows(buf, newest - n_taps + 1, factor, count, h_rev, n_taps, work)
    P = gemm.padded_columns(C, work.itemsize)
    for m in range(count):
        for c in range(C):
            y[m, c] = work[m * P + c]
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
