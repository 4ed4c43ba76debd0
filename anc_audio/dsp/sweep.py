"""Exponential sine sweeps and their deconvolution (Farina's method).

A sweep from f1 to f2 Hz in T seconds, ``x(t) = sin(2 pi f1 L (exp(t / L) - 1))``
with ``L = T / ln(f2 / f1)``, spends equal time per octave; dividing the
spectrum of a recording by the sweep's (regularised outside the band) gives
the band-limited impulse response of every input at once, with harmonic
distortion pushed to negative times.
"""

import numpy as np


def exponential_sweep(f1_hz, f2_hz, duration_s, rate_hz, rms_dbfs=-12.0, fade_s=0.05):
    """An exponential sweep with raised-cosine fades at both ends.

    Parameters
    ----------
    f1_hz, f2_hz : float
        Start and stop frequencies.
    duration_s : float
    rate_hz : float
    rms_dbfs : float
        RMS level, dB re full scale (a sine's peak is 3 dB above its RMS).
    fade_s : float
        Length of each fade.

    Returns
    -------
    ndarray (n,) float64
    """
    if not 0 < f1_hz < f2_hz < rate_hz / 2:
        raise ValueError(f"sweep {f1_hz:g}-{f2_hz:g} Hz must lie between 0 and {rate_hz / 2:g} Hz")
    n = int(round(duration_s * rate_hz))
    t = np.arange(n) / rate_hz
    L = duration_s / np.log(f2_hz / f1_hz)
    x = np.sin(2 * np.pi * f1_hz * L * (np.exp(t / L) - 1.0))
    m = min(int(round(fade_s * rate_hz)), n // 2)
    if m > 0:
        ramp = 0.5 * (1 - np.cos(np.pi * np.arange(m) / m))
        x[:m] *= ramp
        x[n - m:] *= ramp[::-1]
    return np.sqrt(2.0) * 10 ** (rms_dbfs / 20) * x


def band_mask(frequencies, f1_hz, f2_hz, edge=0.1):
    """1 inside [f1, f2], raised-cosine edges a fraction `edge` of an octave wide outside, 0 beyond."""
    f = np.asarray(frequencies, float)
    lo, hi = f1_hz * 2 ** -edge, f2_hz * 2 ** edge
    out = np.zeros_like(f)
    out[(f >= f1_hz) & (f <= f2_hz)] = 1.0
    rise = (f > lo) & (f < f1_hz)
    out[rise] = 0.5 * (1 - np.cos(np.pi * np.log(f[rise] / lo) / np.log(f1_hz / lo)))
    fall = (f > f2_hz) & (f < hi)
    out[fall] = 0.5 * (1 + np.cos(np.pi * np.log(f[fall] / f2_hz) / np.log(hi / f2_hz)))
    return out


def deconvolve(recording, sweep, rate_hz, f1_hz, f2_hz):
    """Band-limited impulse responses of every column of `recording` (frames x channels) to `sweep`.

    Time zero is the first sample of the sweep in the recording; the result
    has as many samples as the recording and is circular (negative times at
    its end).
    """
    y = np.asarray(recording, float)
    n = len(y)
    if len(sweep) > n:
        raise ValueError(f"recording of {n} samples is shorter than the sweep ({len(sweep)})")
    X = np.fft.rfft(sweep, n)
    f = np.fft.rfftfreq(n, 1 / rate_hz)
    mask = band_mask(f, f1_hz, f2_hz)
    inv = np.zeros_like(X)
    keep = mask > 0
    inv[keep] = mask[keep] / X[keep]
    return np.fft.irfft(np.fft.rfft(y, axis=0) * inv[:, None], n, axis=0)


def spectrum(ir, start, length, frequencies, rate_hz, origin=0):
    """DTFT at `frequencies` of ``ir[start : start + length]``, with time zero at sample `origin` of `ir`.

    `start` may be negative (circular, as :func:`deconvolve` returns it).
    Returns complex (F, channels).
    """
    n = len(ir)
    idx = (start + np.arange(length)) % n
    t = (start - origin + np.arange(length)) / rate_hz
    E = np.exp(-2j * np.pi * np.outer(np.asarray(frequencies, float), t))
    return E @ ir[idx]
