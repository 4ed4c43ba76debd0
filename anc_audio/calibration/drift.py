"""A calibration that measures its own drift (A-B-A): the first stage measured again at the end.

With ``calibration.stages: [present, removed, present]`` the lab's drift between the stages is seen in the two
takes of the present stage, which should be equal. :func:`combine` compares them path by path and forms the
stages that G, H_i and H_p are identified from against it:

1. a warming of the air: one speed-of-sound ratio r fitted to all paths at once, the repeat R(f) against the
   first take P(f r) (:func:`~anc_audio.calibration.paths.warp`) times a complex gain of each mic's own, over
   the calibration band (the air turns each path's phase in proportion to frequency and to its delay, a gain
   does neither); its temperature from c = 331.3 + 0.606 T;
2. each mic's own gain and phase: the median over its paths of R / P warped (dB and degrees), what is left of
   the drift once the air is taken out (a preamp, a stand leaning);
3. a mic that moved between the takes (knocked while the body was carried): its paths differ from source to
   source and frequency to frequency, which no gain does. A mic whose repeat, after the air and its own complex
   gain are taken out, is off by more than MOVED_FRACTION of its field and by more than 4 x what the two takes'
   noise floors allow is named.

The stages formed, at the air of the last take (the run's): the present stage is the mean of the first take
warped to that air and the repeat, which cancels a drift linear in time against the removed stage measured
between them (a gain that drifts linearly is at its midpoint in both); the removed stage is warped by the
square root of r, from the middle of the calibration to its end. A moved mic's present paths are the repeat's
alone (both it and the removed stage were measured where the mic stood after the knock).
"""

from dataclasses import dataclass, replace

import numpy as np

from ..rig import speed_of_sound
from .measure import REPEAT  # the stored name of the repeated first stage

MOVED_FRACTION = 0.01  # a mic whose repeat differs by more than this of its field, past the air and its gain
WARN_FRACTION = 0.25  # warn when the repeat differs by this fraction of the scattered field or more
RATIO_SPAN = 0.03  # the speed-of-sound ratios searched: 1 +- this (about +- 17 degC)
FIT_PATHS = 2048  # the air's ratio is fitted on at most this many paths, spread over the rig


@dataclass
class Drift:
    """What the repeated stage says of the lab's drift (JSON-ready through :meth:`summary`).

    Attributes
    ----------
    repeat_error : float
        ||repeat - first|| / ||repeat|| over every path in the band, as measured.
    residual_error : float
        The same once the fitted air and each mic's gain are taken out.
    scattered_fraction : float
        ||present - removed|| / ||present|| at the outer mics (the actuators' paths, the band): what the drift
        competes with.
    temperature_fitted_c : float
        The air's warming from the first take to the repeat.
    per_mic_db, per_mic_deg : list of float
        Each mic's drift (inner then outer), past the air.
    moved_mics : list of int
        The 1-based input channels of the mics that moved.
    """

    repeat_error: float
    residual_error: float
    scattered_fraction: float
    temperature_fitted_c: float
    per_mic_db: list
    per_mic_deg: list
    moved_mics: list

    @property
    def warning(self):
        """One line when the drift is WARN_FRACTION of the scattered field or more, else None."""
        if self.repeat_error < WARN_FRACTION * self.scattered_fraction:
            return None
        moved = f"; moved mics (inputs): {', '.join(map(str, self.moved_mics))}" if self.moved_mics else ""
        return (f"the lab drifted between the stages: the repeated present stage is {100 * self.repeat_error:.1f} % "
                f"off the first, and the scattered field only {100 * self.scattered_fraction:.1f} % of the total "
                f"(warned at a quarter of it); fitted warming {self.temperature_fitted_c:+.2f} degC, "
                f"{100 * self.residual_error:.1f} % left past it and each mic's gain{moved}: the scattered field is "
                "formed against it, but keep the lab still between the stages")

    def summary(self):
        return {"repeat_error": self.repeat_error, "residual_error": self.residual_error,
                "scattered_fraction": self.scattered_fraction, "temperature_fitted_c": self.temperature_fitted_c,
                "per_mic_db": list(self.per_mic_db), "per_mic_deg": list(self.per_mic_deg),
                "moved_mics": list(self.moved_mics), "warning": self.warning}


def formed(key, stages, temperature_c=None):
    """(the stages G, H_i and H_p are identified from, the stages as measured or None, the Drift or None) of a
    calibration's measured `stages`: A-B-A's three formed by :func:`combine`, two passed through."""
    if REPEAT not in stages:
        return {"present": stages["present"], "removed": stages["removed"]}, None, None
    present, removed, report = combine(key, stages["present"], stages["removed"], stages[REPEAT], temperature_c)
    return {"present": present, "removed": removed}, dict(stages), report


def combine(key, present, removed, again, temperature_c=None):
    """The present and removed stages to identify from, formed against the drift that `again` (the present
    stage measured again at the end) shows, and the :class:`Drift`.

    Parameters
    ----------
    key : dict
        The rig's calibration key (its channels and calibration band).
    present, removed, again : Stage
    temperature_c : float, optional
        The air's at the end (only turns the fitted ratio into degrees; default 20 degC).
    """
    from .paths import warp

    ch = key["channels"]
    n_i, A = len(ch["inner"]), len(ch["actuators"])
    mics = list(ch["inner"]) + list(ch["outer"])
    f = present.frequencies
    lo, hi = key["calibration"]["band_hz"]
    band = (f >= lo) & (f <= hi)
    f0 = key["control"]["frequency_hz"]
    cols = [s for s in range(present.frf.shape[2]) if np.all(np.isfinite(present.frf[:, :, s]))
            and np.any(present.frf[:, :, s] != 0) and np.any(again.frf[:, :, s] != 0)]
    P, Q = present.frf[band][:, :, cols], again.frf[band][:, :, cols]
    # the air's ratio from at most FIT_PATHS paths spread over all (one ratio for the whole lab)
    flat = present.frf[:, :, cols].reshape(len(f), -1)
    pick = np.unique(np.linspace(0, flat.shape[1] - 1, min(FIT_PATHS, flat.shape[1])).astype(int))
    first = replace(present, frf=flat[:, pick, None], reference_frf=None, reference_noise=None, recordings={})
    target = again.frf[:, :, cols].reshape(len(f), -1)[band][:, pick, None]

    owner = pick // len(cols)  # each picked path's mic
    c_end = speed_of_sound(20.0 if temperature_c is None else temperature_c)
    floor = np.sqrt(np.nansum(present.noise[band][:, :, cols] ** 2 + again.noise[band][:, :, cols] ** 2,
                              axis=(0, 2)))
    moved = np.zeros(0, int)
    for _ in range(2):  # the air from every mic, then again without the mics that moved (no evidence of it)
        ratio = _golden(_mismatch(warp, first, target, band, f0, owner, len(mics), moved), 1 - RATIO_SPAN,
                        1 + RATIO_SPAN)
        Pw_all = warp(present, ratio, f0)
        Pw = Pw_all.frf[band][:, :, cols]
        # each mic's complex gain past the air, and what is left
        gain = np.sum(np.conj(Pw) * Q, axis=(0, 2)) / np.maximum(np.sum(np.abs(Pw) ** 2, axis=(0, 2)), 1e-300)
        field = np.maximum(np.sqrt(np.sum(np.abs(Q) ** 2, axis=(0, 2))), 1e-300)
        left = np.sqrt(np.sum(np.abs(Q - gain[None, :, None] * Pw) ** 2, axis=(0, 2))) / field
        moved = np.flatnonzero((left > MOVED_FRACTION) & (left > 4 * floor / field))
    warming = (c_end - c_end * ratio) / 0.606  # c_first = c_end r: T(f; c_end) = T(f r; c_first)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = Q / Pw
    per_db = np.nanmedian(20 * np.log10(np.abs(rel)).transpose(1, 0, 2).reshape(len(mics), -1), axis=1)
    per_deg = np.nanmedian(np.degrees(np.angle(rel)).transpose(1, 0, 2).reshape(len(mics), -1), axis=1)
    residual = float(np.sqrt(np.sum((left * field) ** 2)) / np.sqrt(np.sum(field ** 2)))
    outer = slice(n_i, None)
    S = present.frf[band][:, outer, :A] - removed.frf[band][:, outer, :A]
    report = Drift(
        repeat_error=float(np.linalg.norm(Q - P) / np.linalg.norm(Q)), residual_error=residual,
        scattered_fraction=float(np.linalg.norm(S) / np.linalg.norm(present.frf[band][:, outer, :A])),
        temperature_fitted_c=float(warming), per_mic_db=[float(x) for x in per_db],
        per_mic_deg=[float(x) for x in per_deg], moved_mics=[int(mics[m]) for m in moved])
    frf = 0.5 * (Pw_all.frf + again.frf)
    frf[:, moved] = again.frf[:, moved]
    noise = 0.5 * np.sqrt(present.noise ** 2 + again.noise ** 2)
    noise[:, moved] = again.noise[:, moved]
    formed = replace(again, frf=frf, noise=noise, recordings={}, notes=present.notes + again.notes)
    if again.reference_frf is not None:
        formed.reference_frf = 0.5 * (Pw_all.reference_frf + again.reference_frf)
        formed.reference_noise = 0.5 * np.sqrt(present.reference_noise ** 2 + again.reference_noise ** 2)
    return formed, warp(removed, np.sqrt(ratio), f0), report


def _mismatch(warp, first, target, band, f0, owner, mics, moved):
    """The fit's objective for the picked paths of `first` against `target`: what is left at a ratio once each
    mic's own complex gain is fitted too (a gain is not the air), the mics `moved` left out."""
    keep = ~np.isin(owner, moved)
    by_mic = np.zeros((mics, len(owner)))
    by_mic[owner[keep], np.flatnonzero(keep)] = 1.0
    q = target[:, :, 0]

    def mismatch(ratio):
        w = warp(first, ratio, f0).frf[band][:, :, 0]
        wq = by_mic @ np.sum(np.conj(w) * q, axis=0)
        ww = by_mic @ np.sum(np.abs(w) ** 2, axis=0)
        return float(np.sum(np.abs(q[:, keep]) ** 2) - np.sum(np.abs(wq) ** 2 / np.maximum(ww, 1e-300)))

    return mismatch


def _golden(fun, a, b, tol=1e-7):
    """The minimum of a unimodal `fun` on [a, b] by golden-section search (to `tol` in the argument), after a
    coarse scan that picks the bracket (a drift's mismatch has side minima a wavelength of phase away)."""
    grid = np.linspace(a, b, 61)
    i = int(np.argmin([fun(x) for x in grid]))
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    g = (np.sqrt(5) - 1) / 2
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = fun(c), fun(d)
    while b - a > tol:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = fun(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = fun(d)
    return (a + b) / 2
