"""Rig files: one YAML file describes a set-up, real interface or simulated.

:func:`load` reads ``rigs/NAME.yaml`` into frozen dataclasses and validates
everything before any device or solver is touched. Every problem raises a
:class:`~anc_audio.errors.RigError` whose one-line message names the file and
the key path, e.g. ``rigs/x.yaml: scene.outer[3]: position (0.1, 0, 0) m lies
inside the body``. Every key, its type, unit, range and default are in docs/rig-files.md, read
from this reader itself (:mod:`anc_audio.rig_reference`). The scene section, a simulated rig's
physics, is read by :mod:`anc_audio.rig_scene`.
"""

import dataclasses
import hashlib
import json
import math
import re
from dataclasses import dataclass

import numpy as np

from ._schema import Reader, defaults, read_yaml
from .dsp import PASS_FRACTION
from .rig_scene import ModelError, Scene, read_model, read_scene
# the scene's other parts, which its users read from here
from .rig_scene import BetweenStages, Driver, Noise, Primary, speed_of_sound  # noqa: F401
from .surface_mesh import SurfaceMesh

BACKENDS = ("sim", "soundcard")
NAME_PATTERN = re.compile(r"[A-Za-z0-9._-]+")  # a rig's name is a folder name: calibrate/NAME, runs/NAME-...


@dataclass(frozen=True)
class Device:
    """Audio device settings, as python-sounddevice takes them."""

    name: object = None  # substring of the device name, an index, or None for the default
    samplerate_hz: int = 48000
    blocksize: int = 256
    latency: object = "low"  # 'low', 'high' or seconds
    inputs: int = 0  # input channels of the device
    outputs: int = 0  # output channels of the device
    full_scale_v: object = None  # the input voltage (peak) that reads full scale, for sensitivities in V/Pa
    mic_sensitivity: tuple = ()  # (input channel, dBFS of 94 dB SPL) pairs of the mics whose sensitivity is known

    def sensitivity_dbfs(self, channel):
        """The RMS level (dBFS) that input `channel` reads for 94 dB SPL (1 Pa RMS), or None where unknown."""
        return dict(self.mic_sensitivity).get(channel)


@dataclass(frozen=True)
class Channels:
    """1-based device channel numbers, as printed on an interface."""

    inner: tuple
    outer: tuple
    actuators: tuple
    primary: object = None  # output channel driving the primary source
    reference: object = None  # input channel of the reference: the primary's electric drive, or a mic (acoustic)


@dataclass(frozen=True)
class Control:
    """Settings of the adaptive controller."""

    frequency_hz: float = 280.0
    rate_hz: float = 1200.0
    taps: int = 6
    step: object = "auto"  # 'auto' or a positive number
    leakage: float = 0.0
    primary_level: float = 0.5  # peak of the primary's drive when anc-audio generates it, full scale
    reference: str = "tonal"  # 'tonal' (paths fitted at f0) or 'broadband' (fitted over the band)
    source: str = "electric"  # of the reference: the primary's drive, 'acoustic' (a mic, its feedback removed) or
    # 'internal' (no reference: the tone tracked from the inner mics, the reference synthesised)
    track_hz: float = 0.0  # a tone may move this far from frequency_hz: the paths are fitted over f0 +- track_hz
    path_taps: int = None  # taps of the fitted paths G, H_i, H_p (after their bulk delays); default: taps
    update: int = 1  # control samples per W update (1: every sample; more: one matrix product per block)
    precision: str = "float64"  # of the controller's paths and filters: float64 or float32
    band_hz: tuple = None  # band of the broadband drive and evaluation; default: calibration band to 0.4 x rate
    algorithm: str = "auto"  # 'felms', 'preconditioned' (every mode of H at one rate) or 'auto' (preconditioned)
    tones: tuple = ()  # every tone of a frequency_hz list (the first is frequency_hz); () for one tone

    @property
    def frequencies(self):
        """The tones the controller cancels: (frequency_hz,), or the list it was given."""
        return self.tones or (self.frequency_hz,)

    @property
    def beat(self):
        """(f_a, f_b, samples): the two closest tones and their beat period in control samples, rounded up; None
        for one tone."""
        tones = sorted(self.frequencies)
        if len(tones) < 2:
            return None
        a, b = min(zip(tones, tones[1:]), key=lambda ab: ab[1] - ab[0])
        return a, b, int(math.ceil(self.rate_hz / (b - a) - 1e-9))


@dataclass(frozen=True)
class Safety:
    """Loudspeaker protection, always on."""

    output_limit: float = 0.5  # peak, full scale = 1
    ramp_s: float = 1.0


@dataclass(frozen=True)
class CalibrationSettings:
    """How `anc-audio calibrate` measures (sweeps, gates) and identifies."""

    band_hz: tuple = (40.0, 600.0)  # analysis band; the sweeps reach half an octave beyond it
    level_dbfs: float = -12.0  # RMS of each sweep
    sweep_s: float = 2.0
    tail_s: float = 0.5  # silence after each sweep, for the decay and the round trip
    window_s: float = 0.25  # impulse-response window for the FRFs
    frequency_step_hz: float = 5.0
    method: str = "sequential"  # or 'interleaved' (overlapping sweeps, for linear rigs)
    lam: object = "auto"  # 'auto', 'gcv', 'none' or a number relative to the largest singular value
    retakes: int = 2
    snr_min_db: float = 10.0
    keep_raw: bool = True  # store every take's recording in the calibration folder
    temperature_c: float = None  # the air's temperature while measuring (a simulated rig: its scene's)
    stages: tuple = ("present", "removed")  # or A-B-A: ("present", "removed", "present"), the first measured again
    separation: str = "removal"  # or 'in_situ': the direct field from a source model, the body never removed
    source_model: object = None  # a ModelTolerance: how far the source model may be off (in_situ), or None (default)

    @property
    def model_tolerance(self):
        """The source model's stated tolerance (``source_model``, else its defaults)."""
        return self.source_model or ModelTolerance()


@dataclass(frozen=True)
class ModelTolerance:
    """What an in-situ calibration assumes of its source model (``calibration.source_model``): gain and phase as
    :class:`ModelError`, and how far a path's length may be off (the loudspeaker's acoustic centre and the mic's
    place together). It sets the band where the separation holds and the noise the lambda rule sees. The defaults
    are the simulator's: ModelError's and a mic's 5 mm (``scene.position_error_m``)."""

    gain_db: float = 0.1
    phase_deg: float = 1.0
    path_m: float = 0.015


@dataclass(frozen=True)
class Rig:
    """A complete rig, as loaded from its YAML file."""

    name: str
    description: str
    backend: str
    device: Device
    channels: Channels
    control: Control
    safety: Safety
    scene: object  # Scene, or None for a sound-card rig without a model
    calibration: CalibrationSettings = CalibrationSettings()
    path: str = ""

    def hash(self):
        """SHA-256 of everything in the rig that a calibration depends on (not its description or file)."""
        d = to_dict(self, path=False)
        d.pop("description")
        # keys added later: a rig without them keeps its hash (and its calibrations)
        for key in ("floor", "loudspeaker", "between_stages", "cabinets", "primary_cabinet"):
            if d["scene"] is not None and d["scene"][key] is None:
                del d["scene"][key]
        if d["scene"] is not None:
            d["scene"]["body"] = body_key(d["scene"]["body"])
        if tuple(d["calibration"]["stages"]) == CalibrationSettings.stages:
            del d["calibration"]["stages"]
        for section, key, default in ADDED_DEFAULTS:
            if d[section] is not None and d[section].get(key) == default:
                del d[section][key]
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()


# keys added after rigs were hashed, at their defaults as to_dict gives them: left out of the hash there
ADDED_DEFAULTS = (("calibration", "separation", "removal"), ("calibration", "source_model", None),
                  ("scene", "source_model_error", dataclasses.asdict(ModelError())),
                  ("scene", "position_error_m", Scene.position_error_m))


def body_key(body):
    """A body's plain data (:func:`to_dict`'s) as a hash takes it: a mesh body by its content (the digest), not
    its file; another body without the keys of meshes and walls (so that it keeps the hash it had before them)."""
    out = dict(body)
    mesh = out.pop("mesh", None)
    if mesh is not None:
        out["mesh"] = mesh["digest"]
    if out.get("wall", 0) is None:
        del out["wall"]
    return out


def to_dict(rig, path=True):
    """Plain-data (JSON-ready) view of a rig."""

    def plain(v):
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, np.ndarray):
            return v.tolist()
        if isinstance(v, SurfaceMesh):
            return {"file": v.name, "digest": v.digest, "elements": len(v.faces), "notes": list(v.notes)}
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        return v

    d = plain(rig)
    if not path:
        d.pop("path")
    return d


def load(path):
    """Load and validate a rig file.

    Parameters
    ----------
    path : str or Path
        The YAML file.

    Returns
    -------
    Rig

    Raises
    ------
    RigError
        With a one-line message naming the file and the key path.
    """
    return from_dict(read_yaml(path, "rig file"), str(path))


def from_dict(data, source="<rig>", reader=Reader):
    """Validate plain data (as parsed from YAML) into a :class:`Rig`; `reader` checks each value (the rig
    reference's records what it is asked: :mod:`anc_audio.rig_reference`)."""
    r = reader(source)
    top = r.mapping(data, "", required=("name", "backend", "channels"),
                    optional=("description", "device", "control", "safety", "scene", "calibration"))
    backend = r.choice(top["backend"], "backend", BACKENDS)
    channels_map = r.mapping(top["channels"], "channels", required=("inner", "outer", "actuators"),
                             optional=("primary", "reference"))
    channels = Channels(
        inner=r.channel_list(channels_map["inner"], "channels.inner"),
        outer=r.channel_list(channels_map["outer"], "channels.outer"),
        actuators=r.channel_list(channels_map["actuators"], "channels.actuators"),
        primary=r.channel(channels_map.get("primary"), "channels.primary", optional=True),
        reference=r.channel(channels_map.get("reference"), "channels.reference", optional=True),
    )
    device = _device(r, top.get("device"), channels, backend)
    _check_channels(r, channels, device)
    control = _control(r, top.get("control"), device)
    safety = _safety(r, top.get("safety"))
    scene = None
    if backend == "sim" or top.get("scene") is not None:
        if top.get("scene") is None:
            r.fail("scene", "a simulated rig needs a scene")
        scene = read_scene(r, top["scene"], channels)
    calibration = _calibration(r, top.get("calibration"), scene, control, device)
    if control.band_hz is None:  # the broadband drive's default: the calibration band, within the pass band
        control = dataclasses.replace(control, band_hz=(calibration.band_hz[0], min(calibration.band_hz[1],
                                                                        PASS_FRACTION * control.rate_hz)))
    if channels.primary is None and channels.reference is None and control.source != "internal":
        r.fail("channels", "no primary output and no reference input: the controller needs the primary's "
                           "electric drive as its reference (channels.primary or channels.reference), or "
                           "control.reference: internal (the tone tracked from the inner mics)")
    if control.source == "acoustic":
        if channels.reference is None:
            r.fail("control.reference", "an acoustic reference needs the input of its mic: give channels.reference")
        if scene is not None and scene.reference_mic is None:
            r.fail("scene.reference_mic", "a simulated acoustic reference needs the place of its mic: give "
                                          "scene.reference_mic [x, y, z]")
    elif scene is not None and scene.reference_mic is not None and channels.primary is None:
        r.fail("control.reference", "channels.reference is the reference mic of scene.reference_mic, and there is "
                                    "no primary output to take the reference from: set control.reference: acoustic")
    return Rig(name=_name(r, top["name"]), description=r.string(top.get("description", ""), "description"),
               backend=backend, device=device, channels=channels, control=control, safety=safety,
               scene=scene, calibration=calibration, path=source)


def _name(r, value):
    name = r.string(value, "name")
    if not NAME_PATTERN.fullmatch(name) or name in (".", ".."):
        r.fail("name", f"{name!r}: a rig name names its calibration folder: letters, digits and . _ - only "
                       "(not empty, not . or ..)")
    return name


def _device(r, data, channels, backend):
    d = r.mapping(data or {}, "device", optional=("name", "samplerate_hz", "blocksize", "latency", "inputs",
                                                  "outputs", "full_scale_v", "mic_sensitivity"))
    get = defaults(d, Device)  # a key's value, else the dataclass's own default
    name = None if d.get("name") is None else r.name_or_index(d["name"], "device.name")
    inputs_used = channels.inner + channels.outer + ((channels.reference,) if channels.reference else ())
    outputs_used = channels.actuators + ((channels.primary,) if channels.primary else ())
    latency = get("latency")
    if isinstance(latency, str):
        r.choice(latency, "device.latency", ("low", "high"))
    else:
        latency = r.number(latency, "device.latency", "s", low=0.0)
    default_in = max(inputs_used) if backend == "sim" else None
    default_out = max(outputs_used) if backend == "sim" else None
    if backend == "soundcard":
        for key in ("inputs", "outputs"):
            if key not in d:
                r.fail(f"device.{key}", "missing: a sound-card rig states its device's channel count")
    full_scale_v = d.get("full_scale_v")
    if full_scale_v is not None:
        full_scale_v = r.number(full_scale_v, "device.full_scale_v", "V", low=0.0, open_low=True)
    return Device(
        name=name,
        samplerate_hz=r.integer(get("samplerate_hz"), "device.samplerate_hz", "Hz", low=8000, high=384000),
        blocksize=r.integer(get("blocksize"), "device.blocksize", "frames", low=16, high=16384),
        latency=latency,
        inputs=r.integer(d.get("inputs", default_in), "device.inputs", "channels", low=1),
        outputs=r.integer(d.get("outputs", default_out), "device.outputs", "channels", low=1),
        full_scale_v=full_scale_v,
        mic_sensitivity=_sensitivities(r, d.get("mic_sensitivity"), channels, full_scale_v),
    )


SENSITIVITY_UNITS = {"dbfs": None, "v/pa": 1.0, "mv/pa": 1e-3}


def _sensitivities(r, value, channels, full_scale_v):
    """``device.mic_sensitivity``: one value for every mic, or a mapping of input channel to value; each a
    number (the dBFS that 94 dB SPL reads) or text with its unit ("-26 dBFS", "12.5 mV/Pa", "0.05 V/Pa": a
    voltage needs ``device.full_scale_v``). Returns sorted (channel, dBFS of 94 dB SPL) pairs."""
    key = "device.mic_sensitivity"
    mics = channels.inner + channels.outer
    if value is None:
        return ()
    if isinstance(value, dict):
        items = []
        for ch, v in value.items():
            k = f"{key}[{ch}]"
            if isinstance(ch, bool) or not isinstance(ch, int) or ch not in mics:
                r.fail(k, f"{ch!r} is not the input channel of a mic (inner or outer) of this rig")
            items.append((ch, v, k))
    else:
        items = [(ch, value, key) for ch in mics]
    out = []
    for ch, v, k in items:
        if isinstance(v, str):
            num, _, unit = v.strip().partition(" ")
            try:
                number = float(num)
            except ValueError:
                number = None
            if number is None or unit.strip().lower() not in SENSITIVITY_UNITS or not np.isfinite(number):
                r.fail(k, f"{v!r}: expected a number with its unit: dBFS (the level 94 dB SPL reads), V/Pa or mV/Pa")
            scale = SENSITIVITY_UNITS[unit.strip().lower()]
            if scale is not None:
                if number <= 0:
                    r.fail(k, f"{v!r}: a sensitivity in {unit.strip()} must be above 0")
                if full_scale_v is None:
                    r.fail(k, f"{v!r}: a sensitivity in {unit.strip()} needs device.full_scale_v (the input "
                              "voltage, peak, that reads full scale) to be read in dBFS")
                number = float(20 * np.log10(number * scale / full_scale_v))
        else:
            number = r.number(v, k, "dBFS")
        if number >= 0:
            r.fail(k, f"{number:g} dBFS: 94 dB SPL would read at or above full scale; give the level in dBFS "
                      "(below 0) or the sensitivity in V/Pa or mV/Pa")
        out.append((int(ch), round(number, 3)))
    return tuple(sorted(out))


def _check_channels(r, ch, device):
    for kind, groups, count in (
        ("input", (("inner", ch.inner), ("outer", ch.outer), ("reference", (ch.reference,))), device.inputs),
        ("output", (("actuators", ch.actuators), ("primary", (ch.primary,))), device.outputs),
    ):
        seen = {}
        for group, numbers in groups:
            for i, c in enumerate(numbers):
                if c is None:
                    continue
                key = f"channels.{group}" + (f"[{i}]" if group not in ("reference", "primary") else "")
                if c in seen:
                    r.fail(key, f"{kind} channel {c} is already used by channels.{seen[c]}")
                if c > count:
                    r.fail(key, f"{kind} channel {c} is beyond the device's {count} {kind} channels")
                seen[c] = key[len("channels."):]


def _control(r, data, device):
    d = r.mapping(data or {}, "control", optional=("frequency_hz", "rate_hz", "taps", "step", "leakage",
                                                   "primary_level", "reference", "path_taps", "update",
                                                   "precision", "band_hz", "algorithm", "track_hz"))
    get = defaults(d, Control)  # a key's value, else the dataclass's own default
    rate = r.number(get("rate_hz"), "control.rate_hz", "Hz", low=100.0)
    ratio = device.samplerate_hz / rate
    if abs(ratio - round(ratio)) > 1e-9:
        r.fail("control.rate_hz", f"{rate:g} Hz does not divide the device rate {device.samplerate_hz} Hz")
    tones = _tones(r, get("frequency_hz"), rate)
    freq = tones[0]
    step = get("step")
    if isinstance(step, str):
        r.choice(step, "control.step", ("auto",))
    else:
        step = r.number(step, "control.step", "", low=0.0, open_low=True)
    taps = r.integer(get("taps"), "control.taps", "taps", low=1, high=4096)
    band = None
    if d.get("band_hz") is not None:
        band = tuple(r.vector(d["band_hz"], "control.band_hz", "Hz", length=2))
        top = PASS_FRACTION * rate
        if not 0 < band[0] < band[1] <= top:
            r.fail("control.band_hz", f"[{band[0]:g}, {band[1]:g}] Hz must be increasing, positive and at most "
                                      f"{PASS_FRACTION:g} x the control rate ({top:g} Hz), the controller's pass band")
    algorithm = r.choice(get("algorithm"), "control.algorithm", ("auto", "felms", "preconditioned"))
    reference = r.choice(get("reference"), "control.reference", ("tonal", "broadband", "acoustic", "internal"))
    source = reference if reference in ("acoustic", "internal") else "electric"
    reference = "tonal" if source != "electric" else reference  # an acoustic or internal reference is a tone's
    if source == "internal" and len(tones) > 1:
        r.fail("control.reference", "an internal reference tracks one tone: control.frequency_hz is a list")
    track = r.number(get("track_hz"), "control.track_hz", "Hz", low=0.0)
    if track > 0 and reference != "tonal":
        r.fail("control.track_hz", "a tracked band is a tone's: control.reference is broadband")
    if track > 0 and len(tones) > 1:
        r.fail("control.track_hz", "a tracked band is one tone's: control.frequency_hz is a list")
    if track and not 0 < freq - track < freq + track < PASS_FRACTION * rate:
        r.fail("control.track_hz", f"{freq:g} +- {track:g} Hz must stay above 0 and within {PASS_FRACTION:g} x the "
                                   f"control rate ({PASS_FRACTION * rate:g} Hz), the controller's pass band")
    path_taps = r.integer(d.get("path_taps", taps), "control.path_taps", "taps", low=1, high=4096)
    if len(tones) > 1:
        if reference != "tonal":
            r.fail("control.frequency_hz", "a list of tones needs control.reference: tonal")
        for key, n in (("control.taps", taps), ("control.path_taps", path_taps)):
            if n < 2 * len(tones):
                r.fail(key, f"{n} taps cannot match {len(tones)} tones: give at least 2 per tone ({2 * len(tones)})")
    return Control(frequency_hz=freq, rate_hz=rate, taps=taps, algorithm=algorithm,
                   tones=tuple(tones) if len(tones) > 1 else (),
                   step=step, leakage=r.number(get("leakage"), "control.leakage", "", low=0.0, high=1.0),
                   primary_level=r.number(get("primary_level"), "control.primary_level", "full scale",
                                          low=0.0, high=1.0, open_low=True),
                   reference=reference, source=source, track_hz=track, path_taps=path_taps,
                   update=r.integer(get("update"), "control.update", "control samples", low=1, high=65536),
                   precision=r.choice(get("precision"), "control.precision", ("float64", "float32")),
                   band_hz=band)


MAX_TONES = 8


def _tones(r, value, rate):
    """``control.frequency_hz``: one tone, or a list of 2 to MAX_TONES distinct tones (a machine's harmonics),
    each in the controller's pass band (0.4 x the control rate; one tone: below half of it)."""
    key = "control.frequency_hz"
    top = PASS_FRACTION * rate
    if not isinstance(value, list):
        freq = r.number(value, key, "Hz", low=1.0)
        if freq > top:
            r.fail(key, f"{freq:g} Hz is above the controller's pass band ({PASS_FRACTION:g} x the control rate: "
                        f"{top:g} Hz)")
        return [freq]
    if not 2 <= len(value) <= MAX_TONES:
        r.fail(key, f"a list of {len(value)} tones: give 2 to {MAX_TONES}, or one number")
    tones = [r.number(v, f"{key}[{i}]", "Hz", low=1.0) for i, v in enumerate(value)]
    for i, f in enumerate(tones):
        if f > top:
            r.fail(f"{key}[{i}]", f"{f:g} Hz is above the controller's pass band ({PASS_FRACTION:g} x the control "
                                  f"rate: {top:g} Hz)")
    if len(set(tones)) != len(tones):
        r.fail(key, f"{tones}: the tones must differ")
    return tones


def _safety(r, data):
    d = r.mapping(data or {}, "safety", optional=("output_limit", "ramp_s"))
    get = defaults(d, Safety)  # a key's value, else the dataclass's own default
    return Safety(output_limit=r.number(get("output_limit"), "safety.output_limit", "full scale",
                                        low=0.0, high=1.0, open_low=True),
                  ramp_s=r.number(get("ramp_s"), "safety.ramp_s", "s", low=0.0, high=60.0))


def _calibration(r, data, scene, control, device):
    keys = ("band_hz", "level_dbfs", "sweep_s", "tail_s", "window_s", "frequency_step_hz", "method", "lambda",
            "retakes", "snr_min_db", "keep_raw", "temperature_c", "stages", "separation", "source_model")
    d = r.mapping(data or {}, "calibration", optional=keys)
    get = defaults(d, CalibrationSettings)  # a key's value, else the dataclass's own default
    default_band = list(scene.band_hz) if scene is not None else [40.0, 600.0]
    key = "calibration.band_hz" if "band_hz" in d else "scene.band_hz"  # the default is the scene's band
    band = r.vector(d.get("band_hz", default_band), key, "Hz", length=2)
    for f in control.frequencies:
        if not 0 < band[0] < f < band[1]:
            r.fail(key, f"[{band[0]:g}, {band[1]:g}] Hz must contain the control frequency {f:g} Hz"
                        + ("" if "band_hz" in d else " (calibration measures in it)"))
    if band[1] * 2 ** 0.5 >= device.samplerate_hz / 2:
        r.fail("calibration.band_hz", f"{band[1]:g} Hz: the sweep's half octave above it passes Nyquist")
    step = r.number(get("frequency_step_hz"), "calibration.frequency_step_hz", "Hz", low=0.1, high=band[1] - band[0])
    tones = sorted(control.frequencies)
    for a, b in zip(tones, tones[1:]):
        if b - a < step:
            r.fail("control.frequency_hz", f"the tones {a:.10g} and {b:.10g} Hz are closer than the calibration's "
                                           f"frequency step ({step:g} Hz, calibration.frequency_step_hz): it cannot "
                                           "tell them apart")
    lam = get("lambda", "lam")
    if isinstance(lam, str):
        from .calibration.identify import LAMBDA_METHODS

        r.choice(lam, "calibration.lambda", LAMBDA_METHODS)
    else:
        lam = r.number(lam, "calibration.lambda", "relative to the largest singular value", low=0.0)
    sweep = r.number(get("sweep_s"), "calibration.sweep_s", "s", low=0.1, high=600.0)
    return CalibrationSettings(
        band_hz=tuple(band), sweep_s=sweep, lam=lam,
        level_dbfs=r.number(get("level_dbfs"), "calibration.level_dbfs", "dBFS", low=-80.0, high=-3.0),
        tail_s=r.number(get("tail_s"), "calibration.tail_s", "s", low=0.0, high=60.0),
        window_s=r.number(get("window_s"), "calibration.window_s", "s", low=0.01, high=10.0),
        frequency_step_hz=step,
        method=r.choice(get("method"), "calibration.method", ("sequential", "interleaved")),
        retakes=r.integer(get("retakes"), "calibration.retakes", "takes", low=0, high=10),
        snr_min_db=r.number(get("snr_min_db"), "calibration.snr_min_db", "dB", low=-20.0, high=100.0),
        keep_raw=r.boolean(get("keep_raw"), "calibration.keep_raw"),
        temperature_c=None if d.get("temperature_c") is None else r.number(
            d["temperature_c"], "calibration.temperature_c", "degC", low=-50.0, high=60.0),
        stages=_stages(r, get("stages")), separation=_separation(r, get("separation"), d),
        source_model=None if d.get("source_model") is None else read_model(r, d["source_model"],
                                                                         "calibration.source_model", ModelTolerance))


def _separation(r, value, d):
    """calibration.separation: removal (the body taken out for a second stage) or in_situ (no removed stage)."""
    method = r.choice(value, "calibration.separation", ("removal", "in_situ"))
    if method == "in_situ" and "stages" in d and len(d["stages"] or ()) == 3:
        r.fail("calibration.stages", "A-B-A measures the body removed between two present stages, and "
                                     "calibration.separation: in_situ removes nothing: leave stages out")
    return method


def _stages(r, value):
    """calibration.stages: [present, removed], or A-B-A [present, removed, present]."""
    key = "calibration.stages"
    stages = r.choice_list(value, key, ("present", "removed"))
    shown = "[" + ", ".join(stages) + "]"
    if stages[:1] != ("present",):
        r.fail(key, f"{shown} does not start with present: a calibration starts with the body in place "
                    "([present, removed], or [present, removed, present] to measure its drift)")
    if stages not in (("present", "removed"), ("present", "removed", "present")):
        twice = [v for i, v in enumerate(stages) if v in stages[:i]]
        what = f"names {twice[0]} twice" if twice else "has no removed stage"
        r.fail(key, f"{shown} {what}: give [present, removed], or [present, removed, present] (the first stage "
                    "measured again at the end: its drift)")
    return stages
