"""Rig files: one YAML file describes a set-up, real interface or simulated.

:func:`load` reads ``rigs/NAME.yaml`` into frozen dataclasses and validates
everything before any device or solver is touched. Every problem raises a
:class:`~anc_audio.errors.RigError` whose one-line message names the file and
the key path, e.g. ``rigs/x.yaml: scene.outer[3]: position (0.1, 0, 0) m lies
inside the body``. Every key, its type, unit, range and default are in docs/rig-files.md, read
from this reader itself (:mod:`anc_audio.rig_reference`).
"""

import dataclasses
import hashlib
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import geometry, mesh_files
from .acoustics import cabinets
from ._schema import Reader, read_yaml
from .dsp import PASS_FRACTION
from .errors import RigError
from .geometry import Body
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
class ModelError:
    """How far a simulated rig's source model is off (the simulator's truth, seeded; issue 31): each loudspeaker's
    (and the primary's) gain and phase, and its acoustic centre's position, at most (uniform in +-, and in a ball).

    Defaults, as a lab has them: a loudspeaker's free-field response measured once drifts by a tenth of a dB and
    a degree or so with its voice coil's temperature and the air's (our assumption of what a careful lab keeps,
    not a measured figure); the acoustic centre of a closed box at low frequency lies some centimetres in front of
    its baffle, known to about a centimetre unless measured (J. Vanderkooy, "The acoustic center: a new concept for
    loudspeakers at low frequencies", AES 121st Convention, 2006)."""

    gain_db: float = 0.1
    phase_deg: float = 1.0
    position_m: float = 0.01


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
class Primary:
    """The primary (noise) source of a simulated rig."""

    kind: str  # 'point' or 'plane_wave'
    position: tuple = None  # point source, metres
    direction: tuple = None  # plane wave: unit vector towards where the wave comes from
    level_pa: float = 1.0  # peak pressure at the body centre, body removed


@dataclass(frozen=True)
class Driver:
    """A loudspeaker driver in a closed box: its second-order high-pass (resonance and Q) on every source."""

    resonance_hz: float
    q: float


@dataclass(frozen=True)
class BetweenStages:
    """What changes in a lab between a calibration's stages (the simulator's drift, paper section 5): the
    minutes each move of the body takes, the air's warming per such minutes, how far each mic is knocked
    when the body is first moved, each mic's gain drift per such minutes (at most)."""

    minutes: float
    temperature_c: float = 0.0
    mic_offset_m: float = 0.0
    gain_db: float = 0.0


@dataclass(frozen=True)
class Noise:
    """Noise levels of a simulated rig."""

    background_db_spl: float = 30.0
    mic_self_db_spl: float = 25.0


@dataclass(frozen=True)
class Scene:
    """Physics of a simulated rig: the body, where every transducer is, the medium."""

    body: Body
    inner: np.ndarray  # N_i x 3, metres
    outer: np.ndarray  # M_o x 3
    actuators: np.ndarray  # A x 3
    primary: Primary
    temperature_c: float = 20.0
    density: float = 1.204
    noise: Noise = Noise()
    latency_s: float = 0.003  # converter latency, drive sample to recorded sample, acoustics excluded
    loudspeaker_band_hz: tuple = (60.0, 5000.0)  # 2nd-order high-pass and low-pass corners
    loudspeaker_pa_at_1m: float = 2.0  # peak pressure at 1 m, free field, for a full-scale drive
    loudspeaker_thd: float = 0.0  # 2nd and 3rd harmonics of a full-scale sine, each, relative to it
    mic_full_scale_pa: float = 10.0  # peak pressure that reads full scale
    gain_spread_db: float = 1.0  # loudspeaker and mic gains differ from nominal by up to this
    seed: int = 0  # of the gains and the noise
    band_hz: tuple = (40.0, 600.0)
    frequency_step_hz: float = 10.0
    elements_per_wavelength: float = 10.0
    solver: str = "auto"
    reference_mic: tuple = None  # (x, y, z) m of the acoustic reference's mic (channels.reference), or None
    floor: object = None  # a geometry.Floor: a rigid plane under the scene, or None (free field)
    loudspeaker: object = None  # a Driver: the sources' high-pass is its resonance's, or None (the band's)
    between_stages: object = None  # a BetweenStages: the lab's drift between the stages, or None (none)
    cabinets: object = None  # an acoustics.cabinets.Cabinet round every actuator, or None (bare sources)
    primary_cabinet: object = None  # a Cabinet round the primary (a point source), or None
    source_model_error: ModelError = ModelError()  # how far the source model of an in-situ calibration is off
    # how far each mic is from where the rig says, at most (in a ball; seeded): set on stands with a tape
    position_error_m: float = 0.005

    @property
    def speed_of_sound(self):
        """Speed of sound in m/s at the scene's temperature."""
        return speed_of_sound(self.temperature_c)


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


def speed_of_sound(temperature_c):
    """Speed of sound in air in m/s, c = 331.3 + 0.606 T."""
    return 331.3 + 0.606 * temperature_c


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
        scene = _scene(r, top["scene"], channels)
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


def _defaults(d, cls):
    """``get(key, field=key)``: the mapping's value, else the default of the dataclass `cls`'s field (one
    source of every default: the dataclasses; a tuple default comes as a list, like YAML's)."""
    def get(key, field=None):
        default = cls.__dataclass_fields__[field or key].default
        return d.get(key, list(default) if isinstance(default, tuple) else default)
    return get


def _name(r, value):
    name = r.string(value, "name")
    if not NAME_PATTERN.fullmatch(name) or name in (".", ".."):
        r.fail("name", f"{name!r}: a rig name names its calibration folder: letters, digits and . _ - only "
                       "(not empty, not . or ..)")
    return name


def _device(r, data, channels, backend):
    d = r.mapping(data or {}, "device", optional=("name", "samplerate_hz", "blocksize", "latency", "inputs",
                                                  "outputs", "full_scale_v", "mic_sensitivity"))
    get = _defaults(d, Device)  # a key's value, else the dataclass's own default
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
    get = _defaults(d, Control)  # a key's value, else the dataclass's own default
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
    get = _defaults(d, Safety)  # a key's value, else the dataclass's own default
    return Safety(output_limit=r.number(get("output_limit"), "safety.output_limit", "full scale",
                                        low=0.0, high=1.0, open_low=True),
                  ramp_s=r.number(get("ramp_s"), "safety.ramp_s", "s", low=0.0, high=60.0))


def _calibration(r, data, scene, control, device):
    keys = ("band_hz", "level_dbfs", "sweep_s", "tail_s", "window_s", "frequency_step_hz", "method", "lambda",
            "retakes", "snr_min_db", "keep_raw", "temperature_c", "stages", "separation", "source_model")
    d = r.mapping(data or {}, "calibration", optional=keys)
    get = _defaults(d, CalibrationSettings)  # a key's value, else the dataclass's own default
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
        source_model=None if d.get("source_model") is None else _model(r, d["source_model"],
                                                                         "calibration.source_model", ModelTolerance))


def _separation(r, value, d):
    """calibration.separation: removal (the body taken out for a second stage) or in_situ (no removed stage)."""
    method = r.choice(value, "calibration.separation", ("removal", "in_situ"))
    if method == "in_situ" and "stages" in d and len(d["stages"] or ()) == 3:
        r.fail("calibration.stages", "A-B-A measures the body removed between two present stages, and "
                                     "calibration.separation: in_situ removes nothing: leave stages out")
    return method


# the physical ranges of a source model's errors and tolerances (each key: its unit and largest value)
MODEL_LIMITS = {"gain_db": ("dB", 6.0), "phase_deg": ("deg", 90.0), "position_m": ("m", 0.5), "path_m": ("m", 0.5)}


def _model(r, data, key, cls):
    """scene.source_model_error or calibration.source_model: a mapping of the dataclass `cls`'s fields, each at
    least 0 (its default where left out)."""
    names = tuple(cls.__dataclass_fields__)
    d = r.mapping(data, key, optional=names)
    get = _defaults(d, cls)
    return cls(*(r.number(get(n), f"{key}.{n}", MODEL_LIMITS[n][0], low=0.0, high=MODEL_LIMITS[n][1])
                 for n in names))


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


def _scene(r, data, channels):
    d = r.mapping(data, "scene", required=("inner", "outer", "actuators", "primary"),
                  optional=("body", "temperature_c", "density", "noise", "latency_s", "band_hz",
                            "frequency_step_hz", "elements_per_wavelength", "solver", "loudspeaker_band_hz",
                            "loudspeaker_pa_at_1m", "loudspeaker_thd", "mic_full_scale_pa", "gain_spread_db",
                            "seed", "reference_mic", "floor", "loudspeaker", "between_stages", "cabinets",
                            "primary_cabinet", "source_model_error", "position_error_m"))
    get = _defaults(d, Scene)  # a key's value, else the dataclass's own default
    body = _body(r, d.get("body"))
    positions = {}
    for group in ("inner", "outer", "actuators"):
        pts = r.positions(d[group], f"scene.{group}", body)
        expected = len(getattr(channels, group))
        if len(pts) != expected:
            r.fail(f"scene.{group}", f"{len(pts)} positions for {expected} channels in channels.{group}")
        _check_outside(r, pts, f"scene.{group}", body)
        positions[group] = pts
    primary = _primary(r, d["primary"], body)
    reference_mic = None
    if d.get("reference_mic") is not None:
        if channels.reference is None:
            r.fail("scene.reference_mic", "a reference mic needs its input: give channels.reference")
        reference_mic = tuple(r.vector(d["reference_mic"], "scene.reference_mic", "m", length=3))
        _check_outside(r, np.asarray(reference_mic)[None], "scene.reference_mic", body, index=False)
    _check_apart(r, positions, primary, reference_mic)
    floor = None
    if d.get("floor") is not None:
        if body.shape == "wall":
            r.fail("scene.floor", "a wall and a floor together are not modelled (the room is anechoic but for the "
                                  "wall)")
        f = r.mapping(d["floor"], "scene.floor", required=("z",))
        floor = geometry.Floor(r.number(f["z"], "scene.floor.z", "m"))
        _check_above(r, floor, body, positions, primary, reference_mic)
    band = r.vector(get("band_hz"), "scene.band_hz", "Hz", length=2)
    if not 0 < band[0] < band[1]:
        r.fail("scene.band_hz", f"[{band[0]:g}, {band[1]:g}] Hz must be increasing and positive")
    step = r.number(get("frequency_step_hz"), "scene.frequency_step_hz", "Hz", low=0.1, high=band[0])
    n = r.mapping(d.get("noise") or {}, "scene.noise", optional=("background_db_spl", "mic_self_db_spl"))
    noise_get = _defaults(n, Noise)
    noise = Noise(*(r.number(noise_get(k), f"scene.noise.{k}", "dB SPL", low=-200.0, high=140.0)
                    for k in ("background_db_spl", "mic_self_db_spl")))
    speaker = r.vector(get("loudspeaker_band_hz"), "scene.loudspeaker_band_hz", "Hz", length=2)
    if not 0 < speaker[0] < speaker[1]:
        r.fail("scene.loudspeaker_band_hz", f"[{speaker[0]:g}, {speaker[1]:g}] Hz must be increasing and positive")
    driver = None
    if d.get("loudspeaker") is not None:
        ls = r.mapping(d["loudspeaker"], "scene.loudspeaker", required=("resonance_hz", "q"))
        driver = Driver(r.number(ls["resonance_hz"], "scene.loudspeaker.resonance_hz", "Hz", low=0.0, open_low=True),
                        r.number(ls["q"], "scene.loudspeaker.q", "", low=0.0, high=10.0, open_low=True))
        if driver.resonance_hz >= band[1]:
            r.fail("scene.loudspeaker.resonance_hz", f"{driver.resonance_hz:g} Hz: a driver's resonance is below the "
                                                     f"top of the scene's band ({band[1]:g} Hz, scene.band_hz)")
    drift = None if d.get("between_stages") is None else _between_stages(r, d["between_stages"], body, floor,
                                                                          positions, primary, reference_mic)
    boxes = {key: None if d.get(key) is None else _cabinet(r, d[key], f"scene.{key}")
             for key in ("cabinets", "primary_cabinet")}
    if body.shape == "wall" and any(box is not None for box in boxes.values()):
        r.fail("scene.cabinets" if boxes["cabinets"] is not None else "scene.primary_cabinet",
               "cabinets need the BEM, and a wall is solved by its image: leave them out")
    if boxes["primary_cabinet"] is not None and primary.kind != "point":
        r.fail("scene.primary_cabinet", "a plane wave has no loudspeaker to put in a cabinet: give "
                                        "scene.primary.point, or leave the primary's cabinet out")
    scene = Scene(
        body=body, primary=primary, noise=noise, band_hz=tuple(band), frequency_step_hz=step,
        loudspeaker_band_hz=tuple(speaker),
        loudspeaker_pa_at_1m=r.number(get("loudspeaker_pa_at_1m"), "scene.loudspeaker_pa_at_1m", "Pa",
                                      low=0.0, open_low=True),
        loudspeaker_thd=r.number(get("loudspeaker_thd"), "scene.loudspeaker_thd", "", low=0.0, high=0.3),
        mic_full_scale_pa=r.number(get("mic_full_scale_pa"), "scene.mic_full_scale_pa", "Pa",
                                   low=0.0, open_low=True),
        gain_spread_db=r.number(get("gain_spread_db"), "scene.gain_spread_db", "dB", low=0.0, high=20.0),
        seed=r.integer(get("seed"), "scene.seed", "", low=0),
        temperature_c=r.number(get("temperature_c"), "scene.temperature_c", "degC", low=-50.0, high=60.0),
        density=r.number(get("density"), "scene.density", "kg/m^3", low=0.01, high=2000.0),
        latency_s=r.number(get("latency_s"), "scene.latency_s", "s", low=0.0, high=1.0),
        elements_per_wavelength=r.number(get("elements_per_wavelength"), "scene.elements_per_wavelength",
                                         "elements", low=3.0, high=50.0),
        solver=_scene_solver(r, get("solver"), body, floor), reference_mic=reference_mic, floor=floor,
        loudspeaker=driver, between_stages=drift, **boxes, **positions,
        source_model_error=_model(r, d.get("source_model_error") or {}, "scene.source_model_error", ModelError),
        position_error_m=r.number(get("position_error_m"), "scene.position_error_m", "m", low=0.0, high=0.5))
    if boxes["cabinets"] is not None or boxes["primary_cabinet"] is not None:
        _check_cabinets(r, scene)
    if body.shape == "mesh":
        try:
            mesh_files.refinement(body.mesh, band[1], scene.speed_of_sound, scene.elements_per_wavelength)
        except RigError as exc:
            r.fail("scene.body.file", str(exc))
    return scene


def _cabinet(r, data, key):
    """scene.cabinets or scene.primary_cabinet: {size: [width, height, depth]} in metres."""
    c = r.mapping(data, key, required=("size",))
    size = r.vector(c["size"], f"{key}.size", "m", length=3)
    if min(size) <= 0 or max(size) > 5.0:
        r.fail(f"{key}.size", f"[{', '.join(f'{v:g}' for v in size)}] m: a cabinet's width, height and depth are "
                              f"positive (and at most 5 m)")
    return cabinets.Cabinet(tuple(size))


def _check_cabinets(r, scene):
    """Refuse cabinets that overlap each other or the body, or that are over a mic, a source or the floor's other
    side (the first such, in one line); a loudspeaker at the body's centre has no direction to face."""
    if scene.solver == "series":
        r.fail("scene.solver", "loudspeaker cabinets have no series solution: give bem, or auto (the BEM with the "
                               "cabinets)")
    held = [(f"scene.actuators[{i}]", p) for i, p in enumerate(scene.actuators)] if scene.cabinets else []
    if scene.primary_cabinet is not None:
        held.append(("scene.primary.point", scene.primary.position))
    for name, p in held:
        if np.linalg.norm(np.asarray(p) - np.asarray(scene.body.center)) < 1e-6:
            r.fail(name, f"position {_fmt(p)} m is the body's centre: its cabinet faces the body's centre, so it "
                         "needs to be somewhere else")
    points = [(f"scene.{g}[{i}]", p) for g in ("inner", "outer", "actuators") for i, p in enumerate(getattr(scene, g))]
    if scene.primary.kind == "point":
        points.append(("scene.primary.point", scene.primary.position))
    if scene.reference_mic is not None:
        points.append(("scene.reference_mic", scene.reference_mic))
    found = cabinets.collisions(scene, points)
    if found:
        r.fail(*found[0])


def _between_stages(r, data, body, floor, positions, primary, reference_mic):
    """scene.between_stages; a mic offset must leave every mic outside the body, above the floor and clear of
    every source, wherever it is knocked to (the nearest mic is named)."""
    key = "scene.between_stages"
    b = r.mapping(data, key, required=("minutes",), optional=("temperature_c", "mic_offset_m", "gain_db"))
    drift = BetweenStages(
        minutes=r.number(b["minutes"], f"{key}.minutes", "min", low=0.0, high=24 * 60.0, open_low=True),
        temperature_c=r.number(b.get("temperature_c", 0.0), f"{key}.temperature_c", "degC", low=-20.0, high=20.0),
        mic_offset_m=r.number(b.get("mic_offset_m", 0.0), f"{key}.mic_offset_m", "m", low=0.0, high=0.2),
        gain_db=r.number(b.get("gain_db", 0.0), f"{key}.gain_db", "dB", low=0.0, high=6.0))
    if drift.mic_offset_m > 0:
        mics = [(f"scene.{g}[{i}]", np.asarray(p)) for g in ("inner", "outer") for i, p in enumerate(positions[g])]
        if reference_mic is not None:
            mics.append(("scene.reference_mic", np.asarray(reference_mic)))
        sources = list(positions["actuators"]) + ([np.asarray(primary.position)] if primary.kind == "point" else [])
        clear = []
        for name, p in mics:
            gaps = [(float(body.distance(p[None])[0]), "the body")]
            if floor is not None:
                gaps.append((float(p[2] - floor.z), "the floor"))
            gaps += [(float(np.linalg.norm(p - q)) - MIN_SOURCE_DISTANCE_M, "a source") for q in sources]
            clear.append((*min(gaps), name))
        gap, what, name = min(clear)
        if drift.mic_offset_m >= gap:
            r.fail(f"{key}.mic_offset_m", f"{drift.mic_offset_m:g} m could knock {name} into {what} ({gap:.3g} m "
                                           f"away): at most {gap:.3g} m here")
    return drift


def _scene_solver(r, value, body, floor):
    solver = r.choice(value, "scene.solver", ("auto", "series", "bem"))
    if body.shape == "wall" and solver != "auto":
        r.fail("scene.solver", f"a wall is exact by its image, not by the {solver}: give auto")
    if solver == "series" and floor is not None and body.shape != "none":
        r.fail("scene.solver", "a body above a floor has no series solution: give bem, or auto (the BEM with the "
                               "body's image)")
    return solver


FLOOR_TOLERANCE_M = 1e-3  # a body whose lowest point is within this of the floor rests on it


def _check_above(r, floor, body, positions, primary, reference_mic):
    """Refuse a body, a transducer or the primary below a floor (a body resting on it is within a millimetre)."""
    low = body.lowest_z()
    if low < floor.z - FLOOR_TOLERANCE_M:
        r.fail("scene.body", f"its lowest point (z = {low:.4g} m) is below the floor (scene.floor.z = {floor.z:g} "
                             f"m): a body stands on the floor (within {1e3 * FLOOR_TOLERANCE_M:g} mm) or above it")
    points = [(f"scene.{g}[{i}]", p) for g in ("inner", "outer", "actuators") for i, p in enumerate(positions[g])]
    if primary.kind == "point":
        points.append(("scene.primary.point", primary.position))
    elif primary.direction[2] < 0:
        r.fail("scene.primary.plane_wave.from_elevation_deg", "a wave from below the horizon would come through the "
                                                              f"floor (scene.floor.z = {floor.z:g} m)")
    if reference_mic is not None:
        points.append(("scene.reference_mic", reference_mic))
    for key, p in points:
        if p[2] < floor.z:
            r.fail(key, f"position {_fmt(p)} m is below the floor (scene.floor.z = {floor.z:g} m)")


BODY_KEYS = {"none": (), "sphere": ("radius",), "box": ("size",), "cylinder": ("radius", "length", "caps"),
             "mesh": ("file", "units"), "wall": ("point", "normal", "absorber")}
# A porous absorber's flow resistivity (Pa s/m^2) and thickness (m) that a rig may give: from the lightest
# fibrous lining to a dense felt (about 1 to 1000 kPa s/m^2), up to a metre (an anechoic chamber's wedges).
ABSORBER_RESISTIVITY = (1e3, 1e6)
ABSORBER_THICKNESS_M = 1.0


def _body(r, data):
    d = r.mapping(data or {"shape": "none"}, "scene.body", required=("shape",),
                  optional=("size", "radius", "length", "caps", "file", "units", "point", "normal", "absorber",
                            "center", "rotation_deg"))
    shape = r.choice(d["shape"], "scene.body.shape", geometry.BODY_SHAPES)
    if shape == "wall":
        for key in ("center", "rotation_deg"):
            if key in d:
                r.fail(f"scene.body.{key}", "a wall is placed by its point and its normal")
    for key in ("size", "radius", "length", "caps", "file", "units", "point", "normal", "absorber"):
        if key in d and key not in BODY_KEYS[shape]:
            takes = ", ".join(BODY_KEYS[shape]) or "no size"
            r.fail(f"scene.body.{key}", f"a {shape} takes {takes}, not {key}")
    center = tuple(r.vector(d.get("center", [0, 0, 0]), "scene.body.center", "m", length=3))
    rot = d.get("rotation_deg", 0.0)
    rot = (r.number(rot, "scene.body.rotation_deg", "deg"), 0.0, 0.0) if not isinstance(rot, list) else \
        tuple(r.vector(rot, "scene.body.rotation_deg", "deg", length=3))
    if shape == "none":
        return Body("none", (0.0, 0.0, 0.0), center, rot)
    if shape == "wall":
        return _wall(r, d)
    if shape == "mesh":  # its file's origin at the centre
        if not d.get("file"):
            r.fail("scene.body.file", "a mesh body needs its file (STL, OBJ, PLY or gmsh .msh), relative to the rig "
                                      "file")
        path = Path(r.string(d["file"], "scene.body.file")).expanduser()
        units = r.choice(d.get("units", "m"), "scene.body.units", tuple(mesh_files.UNITS))
        if not path.is_absolute() and Path(r.source).parent.is_dir():
            path = Path(r.source).parent / path
        try:
            mesh = mesh_files.read(path, units)
        except RigError as exc:
            r.fail("scene.body.file", str(exc))
        return Body("mesh", tuple(float(v) for v in mesh.extents()), center, rot, mesh)
    if shape in ("sphere", "cylinder"):
        radius = r.number(d.get("radius"), "scene.body.radius", "m", low=0.0, open_low=True)
    if shape == "sphere":
        return Body("sphere", (2 * radius,) * 3, center, rot)
    if shape == "cylinder":  # its axis along x before the rotation
        length = r.number(d.get("length"), "scene.body.length", "m", low=0.0, open_low=True)
        caps = r.choice(d.get("caps", "flat"), "scene.body.caps", ("flat", "round"))
        if caps == "round" and length < 2 * radius:
            r.fail("scene.body.length", f"{length:g} m is shorter than its two round caps (2 x the radius: "
                                        f"{2 * radius:g} m)")
        return Body(geometry.ROUND_CYLINDER if caps == "round" else "cylinder", (length, 2 * radius, 2 * radius),
                    center, rot)
    size = r.vector(d.get("size"), "scene.body.size", "m", length=3)
    if min(size) <= 0:
        r.fail("scene.body.size", f"{_fmt(size)} m: every edge must be positive")
    return Body("box", tuple(size), center, rot)


def _wall(r, d):
    """scene.body: {shape: wall, point, normal, absorber: {flow_resistivity_pa_s_m2, thickness_m}}."""
    from .acoustics.wall import Absorber, Wall

    point = tuple(r.vector(d.get("point"), "scene.body.point", "m", length=3)) if d.get("point") is not None else \
        r.fail("scene.body.point", "a wall needs a point of its plane")
    normal = np.asarray(r.vector(d.get("normal"), "scene.body.normal", "", length=3)) \
        if d.get("normal") is not None else r.fail("scene.body.normal", "a wall needs its normal, towards the room")
    if np.linalg.norm(normal) < 1e-9:
        r.fail("scene.body.normal", f"{_fmt(normal)} has no direction: give the wall's normal, towards the room")
    absorber = None
    if d.get("absorber") is not None:
        a = r.mapping(d["absorber"], "scene.body.absorber", required=("flow_resistivity_pa_s_m2", "thickness_m"))
        low, high = ABSORBER_RESISTIVITY
        absorber = Absorber(
            r.number(a["flow_resistivity_pa_s_m2"], "scene.body.absorber.flow_resistivity_pa_s_m2", "Pa s/m^2",
                     low=low, high=high),
            r.number(a["thickness_m"], "scene.body.absorber.thickness_m", "m", low=0.0, high=ABSORBER_THICKNESS_M,
                     open_low=True))
    wall = Wall(point, tuple(float(v) for v in normal / np.linalg.norm(normal)), absorber)
    return Body("wall", (0.0, 0.0, 0.0), point, (0.0, 0.0, 0.0), wall=wall)


def _primary(r, data, body):
    d = r.mapping(data, "scene.primary", optional=("point", "plane_wave", "level_pa"))
    get = _defaults(d, Primary)  # a key's value, else the dataclass's own default
    level = r.number(get("level_pa"), "scene.primary.level_pa", "Pa", low=0.0, open_low=True)
    if ("point" in d) == ("plane_wave" in d):
        r.fail("scene.primary", "give exactly one of point or plane_wave")
    if "point" in d:
        pos = np.asarray(r.vector(d["point"], "scene.primary.point", "m", length=3))
        _check_outside(r, pos[None], "scene.primary.point", body, index=False)
        return Primary("point", position=tuple(pos), level_pa=level)
    pw = r.mapping(d["plane_wave"], "scene.primary.plane_wave", optional=("from_azimuth_deg", "from_elevation_deg"))
    az = r.number(pw.get("from_azimuth_deg", 0.0), "scene.primary.plane_wave.from_azimuth_deg", "deg")
    el = r.number(pw.get("from_elevation_deg", 0.0), "scene.primary.plane_wave.from_elevation_deg", "deg",
                  low=-90.0, high=90.0)
    direction = tuple(geometry.direction(az, el))
    if body.shape == "wall" and np.dot(direction, body.wall.normal) <= 0:
        r.fail("scene.primary.plane_wave", "the wave would come from behind the wall: it comes from the room's "
                                           f"side (scene.body.normal {_fmt(body.wall.normal)})")
    return Primary("plane_wave", direction=direction, level_pa=level)


MIN_SOURCE_DISTANCE_M = 0.01  # a mic at least this far from every source: a point source's field diverges at r = 0


def _check_apart(r, positions, primary, reference_mic):
    """Refuse a mic (inner, outer, the reference's) within MIN_SOURCE_DISTANCE_M of a loudspeaker or the primary."""
    sources = [(f"scene.actuators[{i}]", p) for i, p in enumerate(positions["actuators"])]
    if primary.kind == "point":
        sources.append(("scene.primary.point", np.asarray(primary.position)))
    mics = [(f"scene.{g}[{i}]", p) for g in ("inner", "outer") for i, p in enumerate(positions[g])]
    if reference_mic is not None:
        mics.append(("scene.reference_mic", np.asarray(reference_mic)))
    for key, p in mics:
        for name, q in sources:
            d = float(np.linalg.norm(np.asarray(p) - q))
            if d < MIN_SOURCE_DISTANCE_M:
                r.fail(key, f"position {_fmt(p)} m is {d:.3g} m from the source {name}: a mic must be at least "
                            f"{MIN_SOURCE_DISTANCE_M:g} m from every source")


def _check_outside(r, pts, key, body, index=True):
    dist = body.distance(pts)
    where = "behind the wall (or on it): everything is on the room's side" if body.shape == "wall" else \
        "inside the body"
    for i in np.flatnonzero(dist <= 0):
        r.fail(f"{key}[{i}]" if index else key, f"position {_fmt(pts[i])} m lies {where}")


def _fmt(v):
    return "(" + ", ".join(f"{x:g}" for x in v) + ")"
