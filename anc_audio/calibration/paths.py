"""The calibration's paths from its two stages: G identified (section 2.2), H_i and H_p measured, and their FIRs
at the control rate (docs/design.md section 5); again without some mics, when they die during a run.

G is the Tikhonov-regularised solution of G T_in = S_out at every frequency:
T_in the actuators' field at the inner mics with the body present, S_out
their scattered field at the outer mics (present minus removed); H_p = T_in
and H_i the actuators' field at the outer mics with the body removed.
"""

from dataclasses import replace

import numpy as np

from ..dsp.spectral import group_delay_at_s
from ..errors import CalibrationError
from ..rig import speed_of_sound
from . import fit
from .identify import estimation_error, identify_band, tikhonov
from .result import Calibration

LAMBDA_CURVE = np.logspace(-6, 0, 49)  # relative lambdas of the error-against-lambda curve


def _s_out(present, removed, n_i, A, outer=None):
    """The actuators' scattered field at the outer mics (F, M_o, A), and the expected norm of its noise per
    frequency (both stages' floors over every outer mic kept and actuator)."""
    rows = slice(n_i, None) if outer is None else n_i + np.asarray(outer, int)
    S_out = present.frf[:, rows, :A] - removed.frf[:, rows, :A]
    noise = np.sqrt(np.nansum(present.noise[:, rows, :A] ** 2 + removed.noise[:, rows, :A] ** 2, axis=(1, 2)))
    return S_out, noise


def tones(key):
    """The control tones of a rig key: [frequency_hz], or its list of tones (the paths are fitted at each)."""
    ctl = key["control"]
    return list(ctl.get("tones") or []) or [ctl["frequency_hz"]]


def from_stages(key, present, removed, lam=None, temperature_c=None, again=None):
    """Identify G, H_i, H_p from the two stages (docs/design.md section 5), or from the stages formed against
    the drift that `again`, the present stage measured again at the end, shows (A-B-A:
    :func:`~anc_audio.calibration.drift.combine`).

    Parameters
    ----------
    key : dict
        :func:`~anc_audio.calibration.matching.rig_key` of the rig (what a stored calibration keeps of it).
    present, removed : Stage
    lam : str or float, optional
        Default: the rig's ``calibration.lambda``.
    temperature_c : float, optional
        The air's temperature while the stages were measured (kept with the calibration).
    again : Stage, optional
        The present stage measured again after the removed one.
    """
    from .drift import REPEAT, formed

    stages, measured, report = formed(key, {"present": present, "removed": removed,
                                            **({} if again is None else {REPEAT: again})}, temperature_c)
    present, removed = stages["present"], stages["removed"]
    ch, ctl = key["channels"], key["control"]
    lam = key["calibration"]["lam"] if lam is None else lam
    n_i, A = len(ch["inner"]), len(ch["actuators"])
    f0 = ctl["frequency_hz"]
    band_hz = key["calibration"]["band_hz"]
    f = present.frequencies
    T_in = present.frf[:, :n_i, :A]
    S_out, noise = _s_out(present, removed, n_i, A)
    G, lam_abs, lam_rel, cond = identify_band(T_in, S_out, lam, noise)
    H_p, H_i = T_in, removed.frf[:, n_i:, :A]
    H = G @ H_p + H_i
    firs = fit.control_firs(f, G, H_i, H_p, device_rate_hz=key["device"]["samplerate_hz"], rate=ctl["rate_hz"],
                            f0=tones(key), taps=ctl["path_taps"], reference=ctl.get("reference", "tonal"),
                            band_lo=band_hz[0], track_hz=ctl.get("track_hz", 0.0))
    if present.reference_frf is not None:  # an acoustic reference: the loudspeakers' feedback into its mic
        firs["F"] = fit.feedback_fir(f, present.reference_frf[:, :A], device_rate_hz=key["device"]["samplerate_hz"],
                                     rate=ctl["rate_hz"], blocksize=key["device"]["blocksize"], f0=tones(key),
                                     taps=ctl["path_taps"], reference=ctl.get("reference", "tonal"),
                                     band_lo=band_hz[0], track_hz=ctl.get("track_hz", 0.0))
    i = int(np.argmin(np.abs(f - f0)))
    p, s = present.frf[i, :n_i, -1], present.frf[i, n_i:, -1] - removed.frf[i, n_i:, -1]
    if np.any(s != 0):  # the primary's scattered field validates G
        err = estimation_error(G[i], p, s)
        svd = np.linalg.svd(T_in[i], full_matrices=False)  # one SVD for the unregularised G and the curve
        err0 = estimation_error(tikhonov(T_in[i], S_out[i], 0.0, svd=svd).G, p, s)
        curve = np.array([[r, estimation_error(tikhonov(T_in[i], S_out[i], r * svd[1][0], svd=svd).G, p, s)]
                          for r in LAMBDA_CURVE])
    else:  # not measured (no primary output and no reference input: an internal reference)
        err = err0 = None
        curve = np.stack([LAMBDA_CURVE, np.full(len(LAMBDA_CURVE), np.nan)], axis=1)
    snr = np.concatenate([present.snr_db[:, :, :A], removed.snr_db[:, :, :A]], axis=1)
    band = (f >= band_hz[0]) & (f <= band_hz[1])
    snr_min = float(np.min(np.median(snr[band], axis=0)))
    return Calibration(rig=key, stages={"present": present, "removed": removed}, lam_method=lam,
                       frequencies=f, G=G, H_i=H_i, H_p=H_p, H=H, lam=lam_abs, lam_relative=lam_rel,
                       condition=cond, firs=firs, estimation_error=err, estimation_error_unregularized=err0,
                       lambda_curve=curve, snr_db_min=snr_min, notes=present.notes + removed.notes,
                       temperature_c=None if temperature_c is None else float(temperature_c), measured=measured,
                       drift=report)


def without(calibration, inner=(), lam=None):
    """The calibration's FIRs with G identified again without the inner mics `inner` (their positions among
    the inner mics), from the stored stage FRFs: the same shapes, those columns of G zero.

    What a run does when inner mics die: the estimate e = G p + H_i u no longer reads them. With the same
    lambda rule as the calibration (`lam`: default its own), on the remaining mics' T_in. Returns a dict of
    Fir like ``calibration.firs``; H_i and H_p are unchanged.
    """
    key = calibration.rig
    ch, ctl = key["channels"], key["control"]
    n_i, A = len(ch["inner"]), len(ch["actuators"])
    lam = key["calibration"]["lam"] if lam is None else lam
    keep = np.setdiff1d(np.arange(n_i), np.asarray(inner, int))
    present, removed = calibration.stages["present"], calibration.stages["removed"]
    f = present.frequencies
    S_out, noise = _s_out(present, removed, n_i, A)
    G = np.zeros(calibration.G.shape, complex)
    if keep.size:
        G[:, :, keep] = identify_band(present.frf[:, keep, :A], S_out, lam, noise)[0]
    firs = dict(calibration.firs)
    firs["G"] = fit.g_fir(f, G, ctl["rate_hz"], f0=tones(key), taps=ctl["path_taps"],
                          reference=ctl.get("reference", "tonal"), band_lo=key["calibration"]["band_hz"][0],
                          track_hz=ctl.get("track_hz", 0.0))
    firs["G"].taps[:, np.asarray(inner, int)] = 0.0  # exactly: a dead mic's reading must not enter e
    return firs


def warp(stage, ratio, f_ref):
    """The stage's FRFs as if measured with the speed of sound c' = c / `ratio` instead of c: for a rigid body
    in air T(f; c') = T(f c / c'; c) (every length counted in wavelengths scales).

    Only the acoustic part scales: the round trip (the converters' and the interface's delay) is taken out
    first and put back after. Each path's remaining bulk delay tau (its group delay at `f_ref`) is taken out
    too, so that what is interpolated across the frequency grid is smooth: A(f) = B(f) exp(-j 2 pi f tau),
    A(f r) = B(f r) exp(-j 2 pi f r tau), B interpolated by a cubic spline (held at the band's edges).
    """
    f = stage.frequencies
    rt = 0.0 if not np.isfinite(stage.round_trip_s) else stage.round_trip_s
    A = stage.frf * np.exp(2j * np.pi * f * rt)[:, None, None]
    tau = group_delay_at_s(f, A, f_ref)
    B = A * np.exp(2j * np.pi * f[:, None, None] * tau[None])
    from scipy.interpolate import CubicSpline

    g = np.clip(f * ratio, f[0], f[-1])
    Bw = CubicSpline(f, B, axis=0)(g)
    frf = Bw * np.exp(-2j * np.pi * g[:, None, None] * tau[None]) * np.exp(-2j * np.pi * f * rt)[:, None, None]
    if stage.reference_frf is None:
        return replace(stage, frf=frf)
    ref = warp(replace(stage, frf=stage.reference_frf[:, None, :], reference_frf=None), ratio, f_ref).frf[:, 0]
    return replace(stage, frf=frf, reference_frf=ref)


def at_temperature(calibration, celsius):
    """The calibration for air at `celsius` (degC): its stages' FRFs warped from the temperature they were
    measured at (:func:`warp`), G identified again and the FIRs fitted on them."""
    if calibration.temperature_c is None:
        raise CalibrationError("the calibration does not say at what temperature it was measured: calibrate with "
                               "--temperature (or calibration.temperature_c in the rig)")
    ratio = speed_of_sound(calibration.temperature_c) / speed_of_sound(celsius)
    f0 = calibration.rig["control"]["frequency_hz"]
    stages = {n: warp(s, ratio, f0) for n, s in calibration.measured_stages.items()}
    from .measure import REPEAT

    out = from_stages(calibration.rig, stages["present"], stages["removed"], calibration.lam_method,
                      temperature_c=celsius, again=stages.get(REPEAT))
    out.separation = calibration.separation  # an in-situ one's model warps with its stages, as they would
    return out
