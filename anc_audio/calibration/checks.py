"""The door for a calibration's numbers: every stage read from a file (anc-audio's own npz, another tool's SOFA
or WAV) or measured, and every set of paths before it is used or written, is checked here once.

A stage is refused, in one line naming where it came from, the stage, the mic or source and the frequency,
when a FRF or a noise floor is not finite or past MAX_GAIN, a noise floor is negative, the frequencies do
not rise, a mic hears nothing from any source, or a loudspeaker is heard by no mic (a primary heard by none was not
measured: no validation, as the calibration then says). Identified paths with a value that is not
finite are never written nor run (:func:`check_paths`). Past this door the identification may trust them.
"""

import numpy as np

from ..errors import CalibrationError

MAX_GAIN = 1e6  # a FRF, noise floor or impulse response past this (120 dB, full scale per full scale) is no measurement


def labels(key, acoustic_row):
    """(mic labels, source labels) of rig key `key`: 'input 3 (inner)', 'actuator 2 (output 2)', ...; with
    `acoustic_row` an acoustic reference's mic is the last receiver."""
    ch = key["channels"]
    mics = [f"input {c} (inner)" for c in ch["inner"]] + [f"input {c} (outer)" for c in ch["outer"]]
    if acoustic_row:
        mics.append(f"input {ch['reference']} (reference mic)")
    sources = [f"actuator {i + 1} (output {c})" for i, c in enumerate(ch["actuators"])]
    sources.append("primary" + (f" (output {ch['primary']})" if ch.get("primary") else " (against the reference)"))
    return mics, sources


def check_stage(stage, key, where, hint=""):
    """Refuse a stage whose numbers are not a measurement (see the module); returns it.

    Parameters
    ----------
    stage : Stage
    key : dict
        The rig key (:func:`~anc_audio.calibration.matching.rig_key`): names the mics and sources.
    where : str
        Where the numbers came from (a file, a folder), first in the message.
    hint : str
        What to do about it, last in the message.
    """
    tail = f": {hint}" if hint else ""
    f = np.asarray(stage.frequencies, float)
    if f.ndim != 1 or f.size == 0 or not np.all(np.isfinite(f)):
        raise CalibrationError(f"{where}: stage {stage.stage}: its frequencies are not a list of finite numbers{tail}")
    if f.size > 1 and not np.all(np.diff(f) > 0):
        i = int(np.flatnonzero(np.diff(f) <= 0)[0])
        raise CalibrationError(f"{where}: stage {stage.stage}: frequency {f[i + 1]:g} Hz after {f[i]:g} Hz: the "
                               f"frequencies must rise{tail}")
    rows = [(stage.frf, stage.noise, False)]
    if stage.reference_frf is not None:
        rows.append((stage.reference_frf[:, None, :], stage.reference_noise[:, None, :], True))
    mics, sources = labels(key, stage.reference_frf is not None)
    for frf, noise, reference in rows:
        names = mics[-1:] if reference else mics[:frf.shape[1]]
        for what, data, bad in (("FRF", frf, ~(np.abs(frf) <= MAX_GAIN)),
                                ("noise floor", noise, np.isinf(noise) | (noise < 0) | (noise > MAX_GAIN))):
            if np.any(bad):
                i, m, s = np.argwhere(bad)[0]
                raise CalibrationError(f"{where}: stage {stage.stage}: the {what} of {names[m]} from "
                                       f"{sources[s]} at {f[i]:g} Hz is {data[i, m, s]}: not a measurement{tail}")
        heard = np.abs(frf) > 0
        for m in np.flatnonzero(~heard.any(axis=(0, 2))):
            raise CalibrationError(f"{where}: stage {stage.stage}: {names[m]} hears nothing (every FRF zero): is it "
                                   f"dead or unplugged?{tail}")
        if not reference:
            silent = np.flatnonzero(~heard.any(axis=(0, 1)))
            for s in silent[silent != frf.shape[2] - 1]:  # (the primary heard by none: not measured)
                raise CalibrationError(f"{where}: stage {stage.stage}: no mic hears {sources[s]} (every FRF zero): "
                                       f"is it connected?{tail}")
    return stage


def check_paths(arrays, where, hint=""):
    """Refuse identified paths (a mapping of names to arrays: G, H_i, H_p, the FIRs' taps ...) with a value
    that is not finite, naming the first such array."""
    for name, value in arrays.items():
        a = np.asarray(value)
        if a.dtype.kind in "fc" and not np.all(np.isfinite(a)):
            raise CalibrationError(f"{where}: {name} holds {int(np.count_nonzero(~np.isfinite(a)))} values that are "
                                   f"not finite{': ' + hint if hint else ''}")


def check_calibration(cal, where, hint=""):
    """:func:`check_paths` of a Calibration's G, H_i, H_p, H and FIR taps."""
    arrays = {"G": cal.G, "H_i": cal.H_i, "H_p": cal.H_p, "H": cal.H}
    arrays.update({f"{k}:taps": fir.taps for k, fir in cal.firs.items()})
    check_paths(arrays, where, hint)
