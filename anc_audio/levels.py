"""Levels: dBFS (RMS re a full scale of 1: a full-scale sine reads -3 dBFS) and, where the rig knows a mic's
sensitivity (``device.mic_sensitivity``: the dBFS that 94 dB SPL reads), dB SPL."""

import numpy as np

SPL_94 = 94.0  # dB SPL of 1 Pa RMS, the level sensitivities are given at
PEAK_DB = 20 * np.log10(np.sqrt(2))  # a sine's peak over its RMS


def dbfs(x):
    """RMS level of `x` (all of it) in dBFS; -inf for silence."""
    with np.errstate(divide="ignore"):
        return float(10 * np.log10(np.mean(np.square(x, dtype=float))))


def spl_offsets_db(rig, channels):
    """dB SPL minus dBFS for each input of `channels`, or None when the sensitivity of any is unknown."""
    sens = [rig.device.sensitivity_dbfs(c) for c in channels]
    if not sens or any(s is None for s in sens):
        return None
    return SPL_94 - np.asarray(sens, float)


def amplitude_levels(amplitudes, rig, channels, peak):
    """(levels, unit) of amplitudes in full scale at the inputs `channels` (peak amplitudes of a tone with
    `peak`, else RMS): dB SPL where every one's sensitivity is known, else dBFS (RMS)."""
    with np.errstate(divide="ignore"):
        db = 20 * np.log10(np.abs(np.asarray(amplitudes, float))) - (PEAK_DB if peak else 0.0)
    offsets = spl_offsets_db(rig, channels)
    return (db, "dB FS") if offsets is None else (db + offsets, "dB SPL")
