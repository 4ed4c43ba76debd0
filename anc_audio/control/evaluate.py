"""How much quieter: lock-in measurement of the scattered field at the outer mics, before and after control.

Usable on hardware as in the paper: the complex amplitude at f0 of every
(decimated) outer mic, against the reference; the measured scattered field
is that total minus the primary's field with the body removed, known from the
calibration. On the simulator the truth taps give the same without any
model, and the frequency-domain optimum (:mod:`anc_audio.control.optimum`) of
the same calibration says what the controller could reach.
"""

import numpy as np

from ..dsp.multirate import control_lowpass, response
from .optimum import DEFAULT_EFFORT, optimal_control


def lock_in(signal, f0, rate_hz, start, stop, origin=0):
    """Complex amplitude at f0 of each column of ``signal[start:stop]``; sample i is at time (origin + i) / rate."""
    n = np.arange(start, stop)
    z = np.exp(-2j * np.pi * f0 * (n + origin) / rate_hz)
    sig = np.asarray(signal)[start:stop]
    return 2 * (z @ (sig if sig.ndim == 2 else sig[:, None])) / max(stop - start, 1)


def reduction_db(before, after):
    """Per point and overall (ratio of summed energies), dB, positive = quieter."""
    per = 20 * np.log10(np.abs(before) / np.maximum(np.abs(after), 1e-300))
    mean = 10 * np.log10(np.sum(np.abs(before) ** 2) / max(np.sum(np.abs(after) ** 2), 1e-300))
    return per, float(mean)


def primary_incident(calibration, generated, primary_level):
    """The primary's field at the decimated outer mics with the body removed, per unit reference phasor."""
    i = calibration.f0_index
    n_i = calibration.G.shape[2]
    frf = calibration.stages["removed"].frf[i, n_i:, -1]
    if not generated:  # measured against the reference input, which is decimated like the mics
        return frf
    key = calibration.rig
    fs = key["device"]["samplerate_hz"]
    h = control_lowpass(fs, key["control"]["rate_hz"])  # the mics' decimation; the reference is generated
    return primary_level * response(h, [calibration.frequencies[i]], fs)[0] * frf


def optimum(calibration, effort=DEFAULT_EFFORT):
    """Reduction (dB, mean over the outer mics) that the optimal control of the estimate reaches on the
    measured scattered field, and on the estimate itself, from the calibration at f0."""
    i = calibration.f0_index
    n_i = calibration.G.shape[2]
    A = calibration.H.shape[2]
    pres, rem = calibration.stages["present"].frf[i], calibration.stages["removed"].frf[i]
    s = pres[n_i:, -1] - rem[n_i:, -1]
    e0 = calibration.G[i] @ pres[:n_i, -1]
    u = optimal_control(calibration.H[i], e0, effort)
    measured = reduction_db(s, s + pres[n_i:, :A] @ u)[1]
    estimated = reduction_db(e0, e0 + calibration.H[i] @ u)[1]
    return measured, estimated


def window_phasors(ctl, incident, start, stop):
    """Estimate e and measured scattered field (outer mics minus the incident primary field, scaled by the
    reference) at f0 over control samples ``start:stop``: (E, S)."""
    f0, fc = ctl.rig.control.frequency_hz, ctl.rate_hz
    outer, e, x = ctl.recorded()
    S = lock_in(outer, f0, fc, start, stop) - incident * lock_in(x, f0, fc, start, stop)[0]
    return lock_in(e, f0, fc, start, stop), S


def evaluate(ctl, calibration, before, after, truth=None):
    """Reductions of a run.

    Parameters
    ----------
    ctl : Controller
    calibration : Calibration
    before, after : (float, float)
        Windows in seconds from the start of the stream: control off, and converged.
    truth : (ndarray, ndarray), optional
        On the simulator: lock-in phasors of the true residual (scattered + actuators) at the outer
        mics in the two windows.

    Returns
    -------
    dict
    """
    fc = ctl.rate_hz
    inc = primary_incident(calibration, ctl.generated, ctl.primary_level)
    Eb, Sb = window_phasors(ctl, inc, *(int(round(t * fc)) for t in before))
    Ea, Sa = window_phasors(ctl, inc, *(int(round(t * fc)) for t in after))
    per, mean = reduction_db(Sb, Sa)
    _, est = reduction_db(Eb, Ea)
    opt_measured, opt_estimated = optimum(calibration)
    out = {"measured_mean": mean, "measured_min": float(per.min()), "estimated_mean": est,
           "optimum_mean": opt_measured, "optimum_estimated_mean": opt_estimated}
    per_mic = {"scattered_before": np.abs(Sb), "scattered_after": np.abs(Sa), "reduction_db": per}
    if truth is not None:
        t_per, out["truth_mean"] = reduction_db(*truth)
        out["truth_min"] = float(t_per.min())
        per_mic["truth_reduction_db"] = t_per
    return out, per_mic


def converged_after_s(ctl, start_s, tolerance_db=1.0):
    """Seconds from the start of control until the smoothed |e|^2 stays within `tolerance_db` of its end."""
    log = ctl.log[: min(ctl.block, ctl.log.shape[0])]
    if len(log) < 4:
        return float("nan")
    level = 10 * np.log10(np.maximum(log[:, 2], 1e-300))
    t = np.arange(len(log)) * ctl.block_s
    final = np.median(level[-max(len(level) // 10, 1):])
    outside = np.flatnonzero((np.abs(level - final) > tolerance_db) & (t >= start_s))
    last = t[outside[-1]] if outside.size else start_s
    return float(max(last - start_s, 0.0))
