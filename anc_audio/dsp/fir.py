"""FIR filters: their frequency response, and from frequency responses on a grid to causal FIRs at a rate.

Two designs. :func:`frf_to_fir` (window method) needs room before the direct
sound for the ringing of its taper (1.5 over the taper's width); :func:`fit_fir`
(least squares with a fixed causal support) fits the band directly and works
with a lead of a few samples, which is what a simulated path with a short
converter latency has.

Each path keeps its bulk delay as a whole number of samples (so that long
propagation delays cost no taps); the rest of its response, which starts a few
samples before the direct sound, becomes the taps. Above the band the
response is tapered to zero with a raised cosine, so that the FIR is band
limited; the DC value, which no solver gives, is extrapolated from the two
lowest frequencies with the direct-sound delay taken out.
"""

from dataclasses import dataclass

import numpy as np

from ..errors import SceneError


@dataclass
class Fir:
    """A matrix of FIR filters with integer bulk delays.

    Attributes
    ----------
    rate_hz : float
    delay : ndarray (R, S) of int
        Samples of pure delay before the first tap.
    taps : ndarray (R, S, L) of float
    pre_arrival_db : ndarray (R, S)
        Energy that the design found earlier than the first tap (more than
        the taper's ringing time before the direct sound), in dB re the
        path's energy: it is lost, and a large value means a wrong delay, a
        wrong sign convention or a response longer than 1 / df.
    """

    rate_hz: float
    delay: np.ndarray
    taps: np.ndarray
    pre_arrival_db: np.ndarray = None
    error: np.ndarray = None  # (R, S): in-band max |FIR - response| / max |response|, where known

    def response(self, frequencies):
        """Complex response at `frequencies` (Hz): (F, R, S)."""
        f = np.asarray(frequencies, float).reshape(-1)
        h = response(np.moveaxis(self.taps, -1, 0), f, self.rate_hz)
        return h * np.exp(-2j * np.pi * f[:, None, None] * self.delay[None] / self.rate_hz)

    def impulse(self, r, s):
        """Full impulse response of path (r, s), bulk delay included."""
        return np.concatenate([np.zeros(self.delay[r, s]), self.taps[r, s]])


def response(h, frequencies, rate_hz):
    """Frequency response (DSP convention) of the FIRs `h`, lag first (L, ...), at `frequencies` (Hz): (F, ...),
    or (...) for one frequency given as a number."""
    f = np.asarray(frequencies, float)
    z = np.exp(-2j * np.pi * np.outer(f.reshape(-1), np.arange(h.shape[0])) / rate_hz)  # F x L
    out = np.tensordot(z, h, axes=(1, 0))
    return out[0] if f.ndim == 0 else out


def taper(frequencies, band_hi, top):
    """1 up to `band_hi`, a raised cosine down to 0 at `top` (Hz), 0 beyond."""
    f = np.asarray(frequencies, float)
    x = np.clip((f - band_hi) / (top - band_hi), 0.0, 1.0)
    return 0.5 * (1 + np.cos(np.pi * x))


def frf_to_fir(frequencies, response, rate_hz, arrival_s, *, band_hi, taps=None, pre_s=None, tail_db=-60.0):
    """Causal FIRs from frequency responses on a uniform grid.

    Parameters
    ----------
    frequencies : ndarray (F,)
        df, 2 df, ..., F df in Hz; the response is tapered from `band_hi` to
        the last frequency.
    response : ndarray (F, R, S) complex
        DSP convention: H(f) = sum_n h[n] exp(-j 2 pi f n / fs).
    rate_hz : float
        Sample rate of the FIRs; ``rate_hz / df`` must be a whole number.
    arrival_s : ndarray (R, S)
        Time of the direct sound on each path, in seconds (>= 0).
    band_hi : float
        Top of the band kept flat, Hz.
    taps : int, optional
        Taps after the bulk delay; by default the shortest length whose tail
        holds less than `tail_db` of every path's energy.
    pre_s : float, optional
        Taps kept before the direct sound for the ringing of the taper;
        default 1.5 over the taper's width.

    Returns
    -------
    Fir
    """
    f = np.asarray(frequencies, float)
    df = f[0]
    if not np.allclose(f, df * np.arange(1, len(f) + 1), rtol=0, atol=1e-9 * df):
        raise SceneError("FIR design needs the frequencies df, 2 df, 3 df, ...")
    n_fft = rate_hz / df
    if abs(n_fft - round(n_fft)) > 1e-6 or round(n_fft) < 2 * len(f):
        raise SceneError(f"rate {rate_hz:g} Hz is not a multiple of the frequency step {df:g} Hz above 2 f_max")
    n_fft = int(round(n_fft))
    arrival = np.asarray(arrival_s, float)
    if np.any(arrival < 0):
        raise SceneError("a path arrives before t = 0: delay its source first")
    pre = int(np.ceil((1.5 / (f[-1] - band_hi) if pre_s is None else pre_s) * rate_hz))
    delay = np.maximum(np.floor(arrival * rate_hz).astype(int) - pre, 0)
    shifted = response * np.exp(2j * np.pi * f[:, None, None] * delay[None] / rate_hz)
    spectrum = np.zeros((n_fft // 2 + 1,) + response.shape[1:], complex)
    spectrum[1:len(f) + 1] = shifted * taper(f, band_hi, f[-1])[:, None, None]
    # DC, which no delay changes: extrapolated where the response is smoothest, with the exact
    # direct-sound delay taken out (a free-field path is then flat)
    aligned = response[:2] * np.exp(2j * np.pi * f[:2, None, None] * arrival[None])
    spectrum[0] = (2 * aligned[0] - aligned[1]).real if len(f) > 1 else aligned[0].real
    h = np.fft.irfft(spectrum, n_fft, axis=0)  # N x R x S, circular
    # the second half holds what wrapped round from before the first tap
    half = h[: n_fft // 2]
    total = np.maximum(np.sum(h**2, axis=0), 1e-300)
    pre_db = 10 * np.log10(np.maximum(np.sum(h[n_fft // 2:] ** 2, axis=0), 1e-300) / total)
    if taps is None:
        energy = np.cumsum((half**2)[::-1], axis=0)[::-1] / np.maximum(np.sum(half**2, axis=0), 1e-300)
        above = np.any(energy > 10 ** (tail_db / 10), axis=(1, 2))
        taps = int(np.max(np.flatnonzero(above))) + 1 if above.any() else 1
        taps = min(n_fft, taps)
    h = h[:taps]
    fade = max(taps // 20, 1)
    h[taps - fade:] *= 0.5 * (1 + np.cos(np.pi * (np.arange(fade) + 1) / (fade + 1)))[:, None, None]
    return Fir(rate_hz=float(rate_hz), delay=delay, taps=np.ascontiguousarray(np.moveaxis(h, 0, -1)),
               pre_arrival_db=pre_db)


def fit_fir(frequencies, response, rate_hz, *, arrival_s, band_hz, taps, lead_s=0.002, stop_weight=0.03,
            out_weight=None, anchor=None, relative=False):
    """Causal FIRs by least squares: the response in band, nothing above the grid.

    Every path gets taps ``delay ... delay + taps - 1`` with ``delay`` `lead_s`
    before its direct sound (or 0); the taps minimise the squared error to
    `response` at the grid frequencies in `band_hz`, plus, weighted by
    `stop_weight`, the response tapered to zero from the top of the band to
    the top of the grid and zero from there to Nyquist (and, weighted by
    `out_weight`, the response below the band). Between the band and the top
    of the grid the response is almost free, which is what lets the filters
    start so close to the direct sound. One pseudo-inverse serves every path.

    Parameters
    ----------
    frequencies : ndarray (F,)
        Increasing, evenly spaced above the band, Hz.
    response : ndarray (F, R, S) complex
        DSP convention.
    rate_hz : float
    arrival_s : ndarray (R, S)
        Direct-sound delay of every path, s.
    band_hz : float or (float, float)
        Top of the fitted band (from 0), or its edges, Hz.
    taps : int
    lead_s : float
        Taps kept before the direct sound.
    stop_weight : float
        Weight of the frequencies above the band against the band.
    out_weight : float, optional
        Weight of the grid frequencies below the band (default `stop_weight`).
    anchor : (float or sequence of float, float), optional
        (frequencies on the grid, weight): one frequency, or several, fitted with
        that weight on top of the rest, for a response that must be right there
        (tonal control, at each tone).
    relative : bool
        Weight each band frequency by the inverse of the paths' RMS response
        there (capped at 100 times the median), so that the fit is as good
        relative to the response where it is weak (a scattered field at low
        frequency, below a loudspeaker's resonance) as where it is strong.

    Returns
    -------
    Fir
        With ``error`` filled in.
    """
    f = np.asarray(frequencies, float)
    lo, hi = (0.0, float(band_hz)) if np.isscalar(band_hz) else map(float, band_hz)
    df = f[1] - f[0] if len(f) > 1 else f[0]
    arrival = np.asarray(arrival_s, float)
    if np.any(arrival < 0):
        raise SceneError("a path arrives before t = 0: delay its source first")
    if f[-1] >= rate_hz / 2:
        raise SceneError(f"rate {rate_hz:g} Hz is too low for a grid up to {f[-1]:g} Hz")
    band = (f >= lo) & (f <= hi)
    below, above = f < lo, f > hi
    beyond = np.arange(f[-1] + df, rate_hz / 2 + 1e-9, df)
    pin = np.zeros(len(f), bool)
    for a in () if anchor is None else np.atleast_1d(anchor[0]):
        pin |= np.abs(f - a) == np.abs(f - a).min()
    fit_f = np.r_[f[band], f[below], f[above], beyond, f[pin]]
    inband = np.ones(band.sum())
    if relative and band.any():
        rms = np.sqrt(np.mean(np.abs(response[band]) ** 2, axis=(1, 2)))
        inband = np.median(rms) / np.maximum(rms, np.median(rms) / 100)
    weight = np.r_[inband, np.full(below.sum(), stop_weight if out_weight is None else out_weight),
                   np.full(above.sum() + len(beyond), stop_weight), np.full(pin.sum(), 0 if anchor is None
                                                                             else anchor[1])]
    n = np.arange(int(taps))
    rows = np.exp(-2j * np.pi * fit_f[:, None] * n / rate_hz)
    pinv = np.linalg.pinv(np.concatenate([rows.real, rows.imag]) * np.r_[weight, weight][:, None], rcond=1e-9)
    delay = np.maximum(np.floor(arrival * rate_hz + 1e-9).astype(int) - int(np.ceil(lead_s * rate_hz - 1e-9)), 0)
    tapered = response[above] * taper(f[above], hi, f[-1])[:, None, None] if above.any() else response[above]
    target = np.concatenate([response[band], response[below], tapered,
                             np.zeros((len(beyond),) + response.shape[1:]), response[pin]])
    target = target * np.exp(2j * np.pi * fit_f[:, None, None] * delay[None] / rate_hz)
    rhs = target * weight[:, None, None]
    h = pinv @ np.concatenate([rhs.real, rhs.imag]).reshape(2 * len(rhs), -1)
    h = h.reshape((len(n),) + response.shape[1:])
    nb = band.sum()
    fitted = np.einsum("fl,lrs->frs", rows[:nb], h)
    scale = np.maximum(np.abs(target[:nb]).max(axis=0), 1e-300)
    error = np.abs(fitted - target[:nb]).max(axis=0) / scale
    return Fir(rate_hz=float(rate_hz), delay=delay, taps=np.ascontiguousarray(np.moveaxis(h, 0, -1)), error=error)
