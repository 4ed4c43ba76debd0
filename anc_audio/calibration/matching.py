"""Which rig a calibration belongs to: the parts of a rig it depends on (its key), their hash, and the check
that refuses a rig that differs from them, naming the first key that does."""

from ..errors import CalibrationError
from ..files import plain, rounded, short
from ..rig import ADDED_DEFAULTS, body_key, to_dict


# Keys added after calibrations were written, and their defaults: at its default such a key is left out of the
# key, so that a calibration written before it existed still matches a rig that does not use it.
ADDED_KEYS = {("scene", "loudspeaker_thd"): 0.0, ("control", "tones"): [], ("control", "source"): "electric",
              ("scene", "reference_mic"): None, ("control", "track_hz"): 0.0,
              ("calibration", "stages"): ["present", "removed"],
              **{(section, name): default for section, name, default in ADDED_DEFAULTS}}
# Device keys that only say how levels read in dB SPL: a calibration does not depend on them.
LEVELS_ONLY = ("full_scale_v", "mic_sensitivity")


def rig_key(rig):
    """The parts of a rig a calibration depends on (plain data)."""
    d = to_dict(rig, path=False)
    device = {k: v for k, v in d["device"].items() if k not in LEVELS_ONLY}
    key = {"name": d["name"], "backend": d["backend"], "device": device, "channels": d["channels"],
           "control": {k: d["control"][k] for k in ("rate_hz", "frequency_hz", "path_taps", "reference", "source",
                                                       "tones", "track_hz")},
           "calibration": {k: v for k, v in d["calibration"].items() if k != "temperature_c"}}
    if d["scene"] is not None:
        key["scene"] = dict(d["scene"], body=body_key(d["scene"]["body"]))
    for (section, name), default in ADDED_KEYS.items():
        if section in key and key[section].get(name) == default:
            key[section] = {k: v for k, v in key[section].items() if k != name}
    return key


def key_hash(key):
    """SHA-256 of the calibration-relevant part of a rig."""
    import hashlib
    import json

    return hashlib.sha256(json.dumps(plain(key), sort_keys=True).encode()).hexdigest()


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def check_rig(key, rig, source):
    """Raise CalibrationError naming the first key where `rig` differs from the calibration's `key` (floats to 9
    decimals: positions made through trigonometry differ in their last bits between CPUs, a calibration carried
    from one computer to another must still match)."""
    have, want = _flatten(plain(rig_key(rig))), _flatten(plain(key))
    for k in sorted(set(have) | set(want)):
        if rounded(have.get(k)) != rounded(want.get(k)):
            raise CalibrationError(f"{source}: calibrated with {k} = {short(want.get(k))}, but rig {rig.name} "
                                   f"has {short(have.get(k))}: run anc-audio calibrate again")
