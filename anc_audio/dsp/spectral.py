"""Cross-spectral estimates against a reference, the H1 response, and the group and bulk delays of paths.

Used where a response is measured against a recorded reference rather than a
known excitation: the primary measured against the reference input during
calibration, and the run's broadband evaluation.
"""

import numpy as np


def group_delay_s(frequencies, resp):
    """Group delay (s), -d phase / d omega, of responses `resp` (F x ...) between neighbouring frequencies:
    (F - 1 x ...), from the phase step between each two (within +-pi: the grid must resolve the delay)."""
    dphi = np.angle(resp[1:] * np.conj(resp[:-1]))
    df = np.diff(frequencies).reshape((-1,) + (1,) * (resp.ndim - 1))
    return -dphi / (2 * np.pi * df)


def median_group_delay_s(frequencies, resp):
    """Each path's median group delay (s) over the frequencies (resp: F x ...)."""
    return np.median(group_delay_s(frequencies, resp), axis=0)


def group_delay_at_s(frequencies, resp, f0):
    """Each path's group delay (s) at f0, over the grid steps on either side of it (resp: F x ...)."""
    i = int(np.argmin(np.abs(np.asarray(frequencies) - f0)))
    a, b = max(i - 1, 0), min(i + 1, len(frequencies) - 1)
    return group_delay_s(np.asarray(frequencies)[[a, b]], resp[[a, b]])[0]


def _delays(response, frequencies, rate_hz):
    """Each column's median group delay in samples at `rate_hz`, at least 0 (a float per column)."""
    if len(frequencies) < 2:
        return np.zeros(np.shape(response)[1:])
    return np.maximum(median_group_delay_s(frequencies, response), 0.0) * rate_hz


def path_delays(response, frequencies, rate_hz):
    """Each column's median group delay over the frequencies, in whole samples at `rate_hz`, at least 0."""
    return np.round(_delays(response, frequencies, rate_hz)).astype(int)


def bulk_delay(response, frequencies, rate_hz):
    """Median group delay (samples at `rate_hz`) of responses (F x columns) over the frequencies."""
    return round(float(np.median(_delays(response, frequencies, rate_hz))))


def band_response(signal, x, frequencies, rate_hz, *, start, stop, segment, lag=0):
    """H1 estimate of each column of ``signal[start:stop]`` against the reference `x` at `frequencies`.

    Hann-windowed segments of `segment` samples, half overlapping; each
    signal segment starts `lag` samples after its reference segment (the
    path's bulk delay: a response that reaches past its segment's end would
    read low) and the phase is put back. Returns the responses (F x columns)
    and the reference's power spectrum there (F,).
    """
    sig = np.asarray(signal)
    ref = np.asarray(x)
    lag = int(max(lag, 0))
    n = stop - start - lag
    seg = min(segment, n)
    w = np.hanning(seg)
    bins = np.asarray(frequencies, float) * seg / rate_hz
    if np.allclose(bins, np.round(bins), atol=1e-6):  # on the segment's FFT grid: the same sums, by FFT
        idx = np.round(bins).astype(int)

        def dft(s):
            return np.fft.rfft(w.reshape((-1,) + (1,) * (s.ndim - 1)) * s, axis=0)[idx]
    else:
        z = np.exp(-2j * np.pi * np.outer(frequencies, np.arange(seg)) / rate_hz) * w  # F x seg

        def dft(s):
            return z @ s
    Sxy = np.zeros((len(frequencies), sig.shape[1]), complex)
    Sxx = np.zeros(len(frequencies))
    for a in range(start, start + max(n - seg, 0) + 1, max(seg // 2, 1)):
        X = dft(ref[a:a + seg])
        Sxy += np.conj(X)[:, None] * dft(sig[a + lag:a + lag + seg])
        Sxx += np.abs(X) ** 2
    shift = np.exp(-2j * np.pi * np.asarray(frequencies) * lag / rate_hz)[:, None]
    return shift * Sxy / np.maximum(Sxx, 1e-300)[:, None], Sxx


def aligned_response(signal, x, frequencies, rate_hz, segment, passes=2):
    """H1 of every column of `signal` against `x` over the whole take, each aligned on its own bulk delay.

    Unaligned, a window reads a delayed path low and its delay short (Hann, 0.1 s: 15 ms reads 14 %
    low and 0.1 ms short); each of `passes` estimates starts a column's segments later by the group
    delay of the one before (see :func:`band_response`). Returns the responses (F x columns) and the
    reference's power spectrum (F,).
    """
    sig = np.asarray(signal)
    n = len(x)
    H, Sxx = band_response(sig, x, frequencies, rate_hz, start=0, stop=n, segment=segment)
    used = np.zeros(sig.shape[1], int)
    for _ in range(passes):
        lags = path_delays(H, frequencies, rate_hz)
        for lag in np.unique(lags[lags != used]):  # only the columns whose alignment changes
            cols = np.flatnonzero((lags == lag) & (lags != used))
            H[:, cols], _ = band_response(sig[:, cols], x, frequencies, rate_hz, start=0, stop=n, segment=segment,
                                          lag=lag)
        used = lags
    return H, Sxx
