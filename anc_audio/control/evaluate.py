"""How much quieter: the scattered field at the outer mics, measured before and after control.

Usable on hardware as in the paper: the response of every (decimated) outer
mic to the reference, at f0 for a tonal reference (a lock-in) or at each
calibration frequency in the control band for a broadband one (cross-spectra
of windowed segments, the H1 estimate); the measured scattered field is that
response minus the primary's field with the body removed, known from the
calibration, and its level is the amplitude at f0 or the band's power
(weighted by the reference's spectrum). Only what is coherent with the
reference counts: background noise is not scattered noise. On the simulator
the truth taps give the same without any model, and the frequency-domain
optimum (:mod:`anc_audio.control.optimum`) of the same calibration says what
the controller could reach.
"""

import numpy as np

from ..calibration.fit import chain_response
from ..dsp.fir import response
from ..dsp.multirate import control_lowpass
from ..dsp.spectral import band_response, bulk_delay
from .optimum import DEFAULT_EFFORT, optimal_control


def lock_in(signal, f0, rate_hz, *, start, stop, origin=0):
    """Complex amplitude at f0 of each column of ``signal[start:stop]``; sample i is at time (origin + i) / rate."""
    n = np.arange(start, stop)
    z = np.exp(-2j * np.pi * f0 * (n + origin) / rate_hz)
    sig = np.asarray(signal)[start:stop]
    return 2 * (z @ (sig if sig.ndim == 2 else sig[:, None])) / max(stop - start, 1)


def energy_db(before, after):
    """10 log10 of the energies `before` over `after` (elementwise for arrays), dB: positive = quieter."""
    return 10 * np.log10(np.maximum(before, 1e-300) / np.maximum(after, 1e-300))


def reduction_db(before, after):
    """Per point and overall (ratio of summed energies) reduction from the amplitudes `before` to `after`, dB,
    positive = quieter."""
    e0, e1 = np.abs(before) ** 2, np.abs(after) ** 2
    return energy_db(e0, e1), float(energy_db(e0.sum(), e1.sum()))


def band_level(response, Sxx):
    """Amplitude (square root of the power, summed over the band, weighted by the reference's spectrum) of
    each column of `response` (F x columns)."""
    w = Sxx / max(Sxx.sum(), 1e-300)
    return np.sqrt((np.abs(response) ** 2).T @ w)


def band_amplitude(signal, rate_hz, band_hz):
    """Square root of each column's power between the band's edges (Welch, 1 Hz resolution)."""
    from scipy.signal import welch

    f, psd = welch(signal, fs=rate_hz, nperseg=min(int(rate_hz), len(signal)), axis=0)
    keep = (f >= band_hz[0]) & (f <= band_hz[1])
    return np.sqrt(psd[keep].sum(axis=0) * (f[1] - f[0]))


def evaluation_indices(calibration, ctl):
    """Indices of the calibration frequencies the evaluation uses: f0, or the control band."""
    f = calibration.frequencies
    if not ctl.broadband:
        return np.array([calibration.f0_index])
    lo, hi = ctl.band_hz
    return np.flatnonzero((f >= lo) & (f <= hi))


def primary_incident(calibration, ctl, indices=None):
    """The primary's field at the decimated outer mics with the body removed, per unit reference (F x M_o),
    at the calibration frequencies `indices` (default: :func:`evaluation_indices`)."""
    if indices is None:
        indices = evaluation_indices(calibration, ctl)
    n_i = calibration.G.shape[2]
    if not ctl.generated:  # against the reference input, which is decimated like the mics
        return calibration.primary_per_reference("removed", indices)[:, n_i:]
    frf = calibration.stages["removed"].frf[indices][:, n_i:, -1]
    key = calibration.rig
    fs, rate, f = key["device"]["samplerate_hz"], key["control"]["rate_hz"], calibration.frequencies[indices]
    if ctl.broadband:  # the generated noise reaches the primary through the interpolator, as the drives do
        chain = chain_response(f, fs, rate)
    else:  # the tone is generated at the device rate: only the mics' decimation
        chain = response(control_lowpass(fs, rate), f, fs)
    return ctl.primary_level * chain[:, None] * frf


def optimum(calibration, indices, weights=None, effort=DEFAULT_EFFORT):
    """Reduction (dB, mean over the outer mics) that the optimal control of the estimate reaches on the
    measured scattered field, and on the estimate itself, from the calibration at the frequencies
    `indices` (each weighted by `weights`, the reference's power there: a band's optimum without the
    causality a real filter has)."""
    n_i = calibration.G.shape[2]
    A = calibration.H.shape[2]
    w = np.ones(len(indices)) if weights is None else np.asarray(weights, float)
    s_b, s_a, e_b, e_a = 0.0, 0.0, 0.0, 0.0
    for i, wi in zip(indices, w):
        pres, rem = calibration.stages["present"].frf[i], calibration.stages["removed"].frf[i]
        s = pres[n_i:, -1] - rem[n_i:, -1]
        e0 = calibration.G[i] @ pres[:n_i, -1]
        u = optimal_control(calibration.H[i], e0, effort)
        s_b += wi * np.sum(np.abs(s) ** 2)
        s_a += wi * np.sum(np.abs(s + pres[n_i:, :A] @ u) ** 2)
        e_b += wi * np.sum(np.abs(e0) ** 2)
        e_a += wi * np.sum(np.abs(e0 + calibration.H[i] @ u) ** 2)
    return float(energy_db(s_b, s_a)), float(energy_db(e_b, e_a))


def causality_margin_s(ctl, levels):
    """How much earlier the reference knows the primary's noise than the loudspeakers can act on it: the
    bulk delay from the reference to the primary's field at the outer mics, less that from the drives to
    the estimate (H), both at the control rate over the band. Broadband feedforward control needs it
    positive; a negative margin leaves only what is predictable of the noise."""
    f = levels.frequencies
    H = response(ctl.H, f, ctl.rate_hz).reshape(len(f), -1)
    return (levels.lag - bulk_delay(H, f, ctl.rate_hz)) / ctl.rate_hz


class Levels:
    """Estimate e and measured scattered field (outer mics minus the incident primary field, scaled by the
    reference) of a run's windows, at f0 (complex amplitudes) or over the band (amplitudes)."""

    def __init__(self, ctl, calibration, indices=None):
        self.ctl = ctl
        self.indices = evaluation_indices(calibration, ctl) if indices is None else np.asarray(indices)
        self.frequencies = calibration.frequencies[self.indices]
        self.incident = primary_incident(calibration, ctl, self.indices)
        self.segment = int(ctl.rate_hz)  # 1 s: resolves the calibration grid
        self.lag = bulk_delay(self.incident, self.frequencies, ctl.rate_hz)

    def window(self, start, stop):
        """(E, S, Sxx) over control samples ``start:stop``; Sxx is the reference's spectrum (broadband)."""
        ctl = self.ctl
        outer, e, x = ctl.recorded(start, stop)
        stop = start + len(e)  # a window past the last sample recorded: what was
        fc = ctl.rate_hz
        if not ctl.broadband:
            f0 = self.frequencies[0]
            span = dict(start=0, stop=stop - start, origin=start)
            S = lock_in(outer, f0, fc, **span) - self.incident[0] * lock_in(x, f0, fc, **span)[0]
            return lock_in(e, f0, fc, **span), S, None
        T, Sxx = band_response(np.hstack([e, outer]), x, self.frequencies, fc, start=0, stop=stop - start,
                               segment=self.segment, lag=self.lag)
        T_e, T_o = T[:, :e.shape[1]], T[:, e.shape[1]:]
        return band_level(T_e, Sxx), band_level(T_o - self.incident, Sxx), Sxx


def evaluate(ctl, calibration, before, after, truth=None):
    """Reductions of a run.

    Parameters
    ----------
    ctl : Controller
    calibration : Calibration
    before, after : (float, float)
        Windows in seconds from the start of the stream: control off, and converged.
    truth : (ndarray, ndarray), optional
        On the simulator: the true residual (scattered + actuators) at the outer mics in the two windows:
        lock-in phasors at f0, or amplitudes over the band.

    Returns
    -------
    dict
    """
    if len(ctl.tones) > 1:
        return _evaluate_tones(ctl, calibration, before, after, truth)
    if ctl.tracked:
        return _evaluate_tracked(ctl, before, after, truth)
    return _evaluate(ctl, calibration, before, after, truth)


def _evaluate_tracked(ctl, before, after, truth):
    """An internal reference: no reference relates the mics to the primary, so nothing measured reads its
    scattered field (nor the optimum: the calibration has no primary's field) and the tone may move: the
    estimate's power in the band the tone may move in, before and after control; the truth (`truth`: the
    primary's scattered field alone and the residual, both in the last window) where the simulator tells it."""
    fc = ctl.rate_hz
    band = ctl.evaluation_band_hz
    Eb, Ea = (band_amplitude(ctl.recorded(int(round(a * fc)), int(round(b * fc)))[1], fc, band)
              for a, b in (before, after))
    out = {"estimated_mean": reduction_db(Eb, Ea)[1], "band_hz": [float(band[0]), float(band[1])]}
    per_mic = {}
    if truth is not None:
        t_per, out["truth_mean"] = reduction_db(*truth)
        out["truth_min"] = float(t_per.min())
        per_mic["truth_reduction_db"] = t_per
    return out, per_mic


def tone_indices(calibration, ctl):
    """The calibration frequencies nearest each of the controller's tones."""
    f = calibration.frequencies
    return [int(np.argmin(np.abs(f - t))) for t in ctl.tones]


def _evaluate_tones(ctl, calibration, before, after, truth):
    """Several tones: each evaluated on its own (its lock-in), and all together (the energies summed over the
    tones, mic by mic), with a row per tone in ``tones``."""
    rows, parts = [], []
    for t, i in enumerate(tone_indices(calibration, ctl)):
        out, pm = _evaluate(ctl, calibration, before, after, None if truth is None else (truth[0][t], truth[1][t]),
                            indices=[i])
        row = {"frequency_hz": float(calibration.frequencies[i])}
        row.update({k: out[k] for k in ("measured_mean", "measured_min", "truth_mean", "optimum_mean") if k in out})
        rows.append(row)
        parts.append(pm)
    Sb = np.sqrt(sum(pm["scattered_before"] ** 2 for pm in parts))
    Sa = np.sqrt(sum(pm["scattered_after"] ** 2 for pm in parts))
    per, mean = reduction_db(Sb, Sa)
    fc = ctl.rate_hz
    est = [Levels(ctl, calibration, [i]) for i in tone_indices(calibration, ctl)]
    Eb = np.sqrt(sum(np.abs(lv.window(*(int(round(x * fc)) for x in before))[0]) ** 2 for lv in est))
    Ea = np.sqrt(sum(np.abs(lv.window(*(int(round(x * fc)) for x in after))[0]) ** 2 for lv in est))
    opt_measured, opt_estimated = optimum(calibration, tone_indices(calibration, ctl))
    out = {"measured_mean": mean, "measured_min": float(per.min()), "estimated_mean": reduction_db(Eb, Ea)[1],
           "optimum_mean": opt_measured, "optimum_estimated_mean": opt_estimated, "tones": rows}
    per_mic = {"scattered_before": Sb, "scattered_after": Sa, "reduction_db": per}
    if truth is not None:
        tb = np.sqrt(np.sum(np.abs(np.asarray(truth[0])) ** 2, axis=0))
        ta = np.sqrt(np.sum(np.abs(np.asarray(truth[1])) ** 2, axis=0))
        t_per, out["truth_mean"] = reduction_db(tb, ta)
        out["truth_min"] = float(t_per.min())
        per_mic["truth_reduction_db"] = t_per
    return out, per_mic


def _evaluate(ctl, calibration, before, after, truth=None, indices=None):
    fc = ctl.rate_hz
    levels = Levels(ctl, calibration, indices)
    Eb, Sb, Sxx = levels.window(*(int(round(t * fc)) for t in before))
    Ea, Sa, _ = levels.window(*(int(round(t * fc)) for t in after))
    per, mean = reduction_db(Sb, Sa)
    _, est = reduction_db(Eb, Ea)
    opt_measured, opt_estimated = optimum(calibration, levels.indices, Sxx)
    out = {"measured_mean": mean, "measured_min": float(per.min()), "estimated_mean": est,
           "optimum_mean": opt_measured, "optimum_estimated_mean": opt_estimated}
    if ctl.broadband:
        out["band_hz"] = [float(levels.frequencies[0]), float(levels.frequencies[-1])]
        out["causality_margin_ms"] = causality_margin_s(ctl, levels) * 1e3
    per_mic = {"scattered_before": np.abs(Sb), "scattered_after": np.abs(Sa), "reduction_db": per}
    if truth is not None:
        t_per, out["truth_mean"] = reduction_db(*truth)
        out["truth_min"] = float(t_per.min())
        per_mic["truth_reduction_db"] = t_per
    return out, per_mic


NOISE_LEVEL_S = 2.0  # a broadband estimate's level for convergence: |e|^2 over this much audio, not one block's
TONES_LEVEL_S = 0.25  # several tones beat within a block (140 Hz apart: 7 ms): their level over this much


def converged_after_s(t, power, start_s, span_s, tolerance_db=1.0):
    """Seconds from the start of control until the level of e stays within `tolerance_db` of its end.

    `t`, `power`: the times and levels |e|^2 of the blocks that adapted or could have (not those frozen: an
    estimate from an xrun's or a faulty input's samples says nothing about convergence), one row a block or
    a few (:class:`~anc_audio.records.Records`' trace). Over `span_s` (:func:`level_span_s`) the level is the
    trailing mean of the rows (a broadband block's wanders by more than the tolerance: measured here, a
    plain FELMS run of 40 s read 35 s whatever its state, and 26 s with the mean over 2 s)."""
    if len(power) < 4:
        return float("nan")
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    n = max(int(round(span_s / dt)), 1)
    if 1 < n < len(power):
        c = np.cumsum(np.r_[0.0, power])
        power, t = (c[n:] - c[:-n]) / n, t[n - 1:]  # trailing means
    level = 10 * np.log10(np.maximum(power, 1e-300))
    final = np.median(level[-max(len(level) // 10, 1):])
    outside = np.flatnonzero((np.abs(level - final) > tolerance_db) & (t >= start_s))
    last = t[outside[-1]] if outside.size else start_s
    return float(max(last - start_s, 0.0))


def level_span_s(ctl):
    """Over how long the estimate's level is averaged for the convergence time: band-limited noise's over
    NOISE_LEVEL_S, several tones' over TONES_LEVEL_S (they beat within a block), one tone's a block's."""
    return NOISE_LEVEL_S if ctl.broadband else TONES_LEVEL_S if len(ctl.tones) > 1 else 0.0