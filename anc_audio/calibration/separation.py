"""In-situ separation (issue 31): the scattered field without removing the body, from a model of the sources.

Where the body cannot be removed (a wall), the calibration measures the
present stage only and subtracts from every measured path the direct field
that a model of its source predicts: ``S = T - D_model``. The model is each
loudspeaker's free-field response and the positions of the loudspeakers and
mics; on the simulator, its own removed field with seeded errors
(:meth:`~anc_audio.backends.simulator.Simulator.source_model`, through the loopback backend's stream). The modelled
direct field takes the removed stage's place (stored as ``stage-removed.npz``,
a stage that was not measured), so G, H_i and H_p are identified from it as
from a removal (docs/design.md, "Identification in place").

The method holds where the model's error is small against what it separates:
its relative uncertainty (:func:`uncertainty`: gain, phase, and a path length's
error times the wavenumber) times the direct field, against the separated
scattered field at the outer mics. :func:`band` is the stretch of calibration
frequencies where that ratio stays under :data:`HOLDS_BELOW`; a control tone
outside it is refused (:func:`check`).
"""

import numpy as np

from ..errors import CalibrationError
from ..rig import speed_of_sound
from .measure import Stage

METHODS = ("removal", "in_situ")
# The separation holds where the model's uncertainty is at most this part of the scattered field it separates at
# the outer mics: G is then off by about as much, and control reduces the scattered field by at most about
# 20 log10(1 / 0.2) = 14 dB, above the 10 dB a control is worth.
HOLDS_BELOW = 0.2


def uncertainty(frequencies, tolerance, speed):
    """The relative uncertainty (F,) of a modelled direct field with `tolerance` (rig.ModelTolerance): its gain's,
    its phase's and its path length's errors, in quadrature (the last grows with the wavenumber)."""
    k = 2 * np.pi * np.asarray(frequencies, float) / speed
    gain = 10 ** (tolerance.gain_db / 20) - 1
    return np.sqrt(gain**2 + np.deg2rad(tolerance.phase_deg) ** 2 + (k * tolerance.path_m) ** 2)


def refuse_before(rig, backend):
    """A CalibrationError (one line) when an in-situ calibration of `rig` on `backend` cannot be made, before any
    take: the source model's place and the rig's sources must be known."""
    if getattr(backend, "source_model", None) is None:
        raise CalibrationError(f"{rig.path}: calibration.separation: in_situ needs a model of every loudspeaker's "
                               "direct field (its free-field response and where it and the mics are): the simulator "
                               "has its own; a source model measured on hardware is not read yet: use removal")
    if rig.channels.primary is None and rig.control.source == "acoustic":
        raise CalibrationError(f"{rig.path}: calibration.separation: in_situ models the primary's direct field per "
                               "unit of its drive, and an acoustic reference's mic hears the wall too: give the "
                               "primary an output (channels.primary), or use removal")


def modelled_stage(rig, backend, present):
    """The direct field of every source at every mic that the source model predicts, as a stage in the removed
    stage's place. Its noise floor is zero: a model has no measurement noise, and its error is not a white noise
    for the lambda rule to weigh (it is each source's gain and phase, and each path's length): taken as noise
    (its uncertainty times the field), it regularised G to 12.4 % error where the present stage's noise alone
    gives 4.5 % (active-wall at 60 Hz, against the removal's 4.8 %)."""
    f = present.frequencies
    D = backend.source_model(f)
    u = uncertainty(f, rig.calibration.model_tolerance, speed_of_sound(backend.simulator.temperature_c))
    note = (f"removed/model: not measured: the direct field of the source model (in situ), its uncertainty "
            f"{100 * u[0]:.1f}-{100 * u[-1]:.1f} % over {f[0]:g}-{f[-1]:g} Hz")
    return Stage("removed", f, D, np.zeros(D.shape), np.full(D.shape[2], np.nan), notes=[note])


def uncertainty_ratio(frequencies, present, direct, tolerance, speed):
    """The model's uncertainty on the direct field `direct` against the scattered field it separates from
    `present` (both F x mics x sources: the actuators at the outer mics), at each frequency (Frobenius norms)."""
    direct = np.asarray(direct)
    scattered = np.linalg.norm(np.asarray(present) - direct, axis=(1, 2))
    return uncertainty(frequencies, tolerance, speed) * np.linalg.norm(direct, axis=(1, 2)) / np.maximum(
        scattered, 1e-300)


def band(present, direct, n_i, A, tolerance, speed, within=None):
    """The calibration frequencies where the in-situ separation holds: (lo, hi) Hz, the longest stretch of them
    where the model's uncertainty on the actuators' direct field at the outer mics is at most
    :data:`HOLDS_BELOW` of the scattered field it separates (Frobenius norms over mics and actuators), `within`
    (lo, hi) Hz when given; and that ratio at every frequency. (None, ratio) where it holds nowhere."""
    f = present.frequencies
    ratio = uncertainty_ratio(f, present.frf[:, n_i:, :A], direct.frf[:, n_i:, :A], tolerance, speed)
    ok = ratio <= HOLDS_BELOW
    if within is not None:
        ok &= (f >= within[0]) & (f <= within[1])
    best, run = None, None
    for i, good in enumerate(ok):
        if good:
            run = (run[0], i) if run else (i, i)
            if best is None or run[1] - run[0] > best[1] - best[0]:
                best = run
        else:
            run = None
    return (None if best is None else (float(f[best[0]]), float(f[best[1]]))), ratio


def check(rig, held, ratio, frequencies):
    """Refuse (one line) a control tone outside the band `held` where the separation holds: the band, the ratio at
    the tone and what would widen it."""
    tol = rig.calibration.model_tolerance
    where = ("nowhere in the calibration band" if held is None else f"over {held[0]:g}-{held[1]:g} Hz")
    ctl = rig.control
    if ctl.reference == "broadband" and held is not None and not held[0] <= ctl.band_hz[0] < ctl.band_hz[1] <= held[1]:
        raise CalibrationError(
            f"{rig.path}: control.band_hz: [{ctl.band_hz[0]:g}, {ctl.band_hz[1]:g}] Hz reaches beyond the band where "
            f"calibration.separation: in_situ holds for this rig ({held[0]:g}-{held[1]:g} Hz: there the source "
            f"model's uncertainty stays under {100 * HOLDS_BELOW:.0f} % of the scattered field it separates): narrow "
            "the control band, or widen the separation's (a more accurate source model, mics whose positions are "
            "known better)")
    for f0 in rig.control.frequencies:
        if held is not None and held[0] <= f0 <= held[1]:
            continue
        i = int(np.argmin(np.abs(frequencies - f0)))
        raise CalibrationError(
            f"{rig.path}: calibration.separation: in_situ does not hold at {f0:g} Hz: the source model's uncertainty "
            f"({tol.gain_db:g} dB, {tol.phase_deg:g} deg, {1e3 * tol.path_m:g} mm of path: calibration.source_model) "
            f"is {100 * ratio[i]:.0f} % of the scattered field it separates at the outer mics, over "
            f"{100 * HOLDS_BELOW:.0f} %; it holds {where} for this rig: a more accurate source model, mics whose "
            "positions are known better, or outer mics where the reflection is stronger would widen it")


def summary(rig, held, truth=None):
    """What a calibration says of its separation: ``{method, band_hz}`` (removal: the calibration band), and on the
    simulator beside an in-situ one the removal's truth (:func:`truth_errors`)."""
    cal = rig.calibration
    out = {"method": cal.separation, "band_hz": list(cal.band_hz if held is None else held)}
    if cal.separation == "in_situ":
        tol = cal.model_tolerance
        out["source_model"] = {"gain_db": tol.gain_db, "phase_deg": tol.phase_deg, "path_m": tol.path_m}
    return out if truth is None else {**out, **truth}


def truth_errors(in_situ, removal):
    """The estimation errors at f0 of the in-situ calibration `in_situ` and of the removal-based one `removal` of the
    same rig, both against the primary's scattered field that the removal measured (the simulator's truth)."""
    from .identify import estimation_error

    i = removal.f0_index
    n_i = removal.G.shape[2]
    s, _ = removal.scattered_primary()
    p = removal.stages["present"].frf[i, :n_i, -1]
    return {"estimation_error_in_situ": float(estimation_error(in_situ.G[i], p, s)),
            "estimation_error_removal": removal.estimation_error}
