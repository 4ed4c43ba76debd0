"""The rig file's reference, read from the reader itself: every key, its type, unit, range and default.

:func:`schema` loads a few example rigs through a :class:`~anc_audio._schema.Reader` that records what each
check was asked (the keys a mapping allows, a number's unit and range, a choice's words, the value a key
absent from the file was given: its default), so the reference cannot drift from the code that reads rig
files. Only what a key is for is written by hand, in :data:`MEANINGS`; :func:`check` fails when a key the
reader accepts has no meaning here, or a meaning names a key the reader does not accept (docs/build and a
test call it). :func:`markdown` renders the tables of docs/rig-files.md.
"""

import re

from . import rig as rig_module
from ._schema import Reader, _join

# What each key is for (the reader says the rest). A second string is a default the reader cannot show by
# one value: one that depends on the rest of the rig.
MEANINGS = {
    "name": "rig name; names the calibration folder (letters, digits, `.`, `_`, `-`)",
    "description": "free text",
    "backend": "`sim` (the loopback simulator) or `soundcard` (PortAudio)",
    "device": "the audio interface",
    "device.name": ("substring of the device's name, or its index (as python-sounddevice takes them)",
                    "the default device"),
    "device.samplerate_hz": "the device's sample rate",
    "device.blocksize": "frames per callback",
    "device.latency": "`low`, `high` (PortAudio's suggestions) or seconds",
    "device.inputs": ("input channels of the device; required for `soundcard`", "sim: the highest input used"),
    "device.outputs": ("output channels of the device; required for `soundcard`", "sim: the highest output used"),
    "device.full_scale_v": "the input voltage (peak) that reads full scale; needed for sensitivities in V/Pa",
    "device.mic_sensitivity": "the mics' sensitivity: one value for every mic, or a mapping of input channel to "
                              "value; a number is the dBFS that 94 dB SPL reads, text gives its unit "
                              "(`\"-26 dBFS\"`, `\"12.5 mV/Pa\"`, `\"0.05 V/Pa\"`). Levels then read in dB SPL "
                              "(probe, run's live table, figure and `per_mic`); a calibration does not depend on it",
    "channels": "which device channel is which transducer (1-based, as printed on an interface; inputs and "
                "outputs numbered separately; numbers and ranges such as `\"1-18\"`)",
    "channels.inner": "inner mics (the total pressure p), N_i of them",
    "channels.outer": "outer (error) mics, M_o of them",
    "channels.actuators": "control loudspeakers, A of them",
    "channels.primary": "the output driving the primary source",
    "channels.reference": "the input carrying the primary's electric drive, or the reference mic "
                          "(`control.reference: acoustic`)",
    "control": "the controller",
    "control.frequency_hz": "the tone to control, in the controller's pass band (0.4 x the control rate); or a "
                            "list of 2 to 8 tones (a machine's harmonics), each in the pass band and at least "
                            "`calibration.frequency_step_hz` apart",
    "control.rate_hz": "control rate; must divide `device.samplerate_hz`",
    "control.taps": "taps K of the control filters W",
    "control.path_taps": ("taps of the fitted paths G, H_i, H_p (after each path's bulk delay)", "`control.taps`"),
    "control.update": "W changes once per this many control samples (1: the per-sample FELMS; more: each "
                      "product runs over the block's samples at once)",
    "control.precision": "of the controller's paths, filters and products",
    "control.band_hz": ("band of the generated broadband drive and of the broadband evaluation",
                        "the calibration band, up to 0.4 x the control rate"),
    "control.step": "the FELMS step, or `auto`",
    "control.track_hz": "the tone may move this far from `frequency_hz` (an internal reference's glide): G, H_i "
                        "and H_p fitted over f0 +- track_hz",
    "control.algorithm": "`felms`, `preconditioned` (every mode of H converges at one rate: at f0 for a tone, "
                         "over the band for broadband, where every mode of the reference's autocorrelation does "
                         "too) or `auto` (preconditioned)",
    "control.leakage": "leakage beta",
    "control.reference": "`tonal`: a tone at f0, paths fitted at and around f0; `broadband`: band-limited noise, "
                         "paths fitted by least squares over the band; "
                         "`acoustic`: a tone read from a reference mic on `channels.reference`, the loudspeakers' "
                         "feedback into it removed; `internal`: no reference input, the tone tracked from the "
                         "inner mics and the reference synthesised",
    "control.primary_level": "peak of the primary's drive when anc-audio plays it on `channels.primary` (the "
                             "simulator's `level_pa` is at 0.5)",
    "safety": "what protects the loudspeakers (always on)",
    "safety.output_limit": "no loudspeaker sample exceeds it",
    "safety.ramp_s": "ramp-in and fade-out time",
    "calibration": "how `calibrate` measures and identifies",
    "calibration.band_hz": ("analysis band; must contain the control tone; sweeps reach half an octave beyond it",
                            "the scene's band, else [40, 600]"),
    "calibration.level_dbfs": "RMS of each sweep",
    "calibration.sweep_s": "sweep duration",
    "calibration.tail_s": "silence after each sweep (decay, round trip)",
    "calibration.window_s": "impulse-response window per source (interleaved sweeps)",
    "calibration.frequency_step_hz": "identification grid",
    "calibration.stages": "the stages in the order measured: `[present, removed]`, or A-B-A `[present, removed, "
                          "present]`: the first stage measured again at the end, its drift reported and the "
                          "scattered field formed against it",
    "calibration.method": "one loudspeaker after the other, or interleaved sweeps",
    "calibration.separation": "`removal` (a second stage with the body taken out) or `in_situ` (the body stays: "
                              "each source's direct field from a source model is subtracted; the simulator's own "
                              "model, with the errors of `scene.source_model_error` and `scene.position_error_m`)",
    "calibration.source_model": ("what `in_situ` assumes of its source model: it sets the band where the "
                                 "separation holds (a tone outside it is refused)", "the keys' defaults"),
    "calibration.source_model.gain_db": "each loudspeaker's gain may be off by this",
    "calibration.source_model.phase_deg": "... its phase by this",
    "calibration.source_model.path_m": "... and a path's length by this (the acoustic centre's and the mic's "
                                       "places together)",
    "calibration.lambda": "Tikhonov's lambda: `auto` (the larger of `discrepancy` and `loo`), `discrepancy`, "
                          "`loo`, `gcv`, `none`, or a number relative to the largest singular value",
    "calibration.retakes": "retakes after an xrun or clipping (`probe`: after an xrun)",
    "calibration.snr_min_db": "a mic under it is refused as dead",
    "calibration.keep_raw": "keep every take's recording in the folder",
    "calibration.temperature_c": ("the air's temperature while measuring, kept for `run --temperature`",
                                  "the simulator's air; else unknown"),
    "scene": "the physics of a simulated rig: required for `sim`; optional on hardware, for `study`",
    "scene.body": ("the rigid body", "none"),
    "scene.body.shape": "`none`, `sphere`, `box`, `cylinder`, `mesh` (a closed surface read from a file) or "
                        "`wall` (an infinite plane, rigid or lined)",
    "scene.body.point": ("a point of a wall's plane", "required for a wall"),
    "scene.body.normal": ("a wall's normal, towards the room (everything is on that side)", "required for a wall"),
    "scene.body.absorber": ("a porous lining of the wall on its rigid backing (Miki's model; its reflection by "
                            "the plane-wave coefficient at each ray's angle)", "none: a rigid wall"),
    "scene.body.absorber.flow_resistivity_pa_s_m2": "the lining's flow resistivity",
    "scene.body.absorber.thickness_m": "the lining's thickness",
    "scene.body.size": ("edge lengths [x, y, z] in the body frame (a box)", "required for a box"),
    "scene.body.radius": ("radius (a sphere, a cylinder)", "required for a sphere or a cylinder"),
    "scene.body.length": ("a cylinder's length, end to end (its round caps included); its axis is x before the "
                          "rotation", "required for a cylinder"),
    "scene.body.caps": "a cylinder's ends: `flat`, or `round` (hemispheres)",
    "scene.body.file": ("a mesh body's file: STL (ASCII or binary), OBJ, PLY or gmsh .msh, relative to the rig "
                        "file; checked before any solve (closed, a 2-manifold, consistent winding; what is mended "
                        "is said by `check`); the extra `mesh`", "required for a mesh"),
    "scene.body.units": ("a mesh file's units: `m`, `cm`, `mm` or `in`", "m"),
    "scene.body.center": "centre (a mesh: where its file's origin goes)",
    "scene.body.rotation_deg": "yaw, or [yaw, pitch, roll] (intrinsic z-y'-x'')",
    "scene.inner": "positions of the inner mics, one per channel: a list of points [x, y, z] and generators, "
                   "or one generator",
    "scene.outer": "positions of the outer mics, as `scene.inner`",
    "scene.actuators": "positions of the loudspeakers, as `scene.inner`",
    "scene.primary": "the primary noise: exactly one of `point` and `plane_wave`",
    "scene.primary.point": "a point source at [x, y, z]",
    "scene.primary.plane_wave": "a plane wave",
    "scene.primary.plane_wave.from_azimuth_deg": "the azimuth it comes from ...",
    "scene.primary.plane_wave.from_elevation_deg": "... and the elevation",
    "scene.primary.level_pa": "peak pressure of the primary at the body centre, body removed (1 Pa = 91 dB SPL)",
    "scene.temperature_c": "sets the speed of sound",
    "scene.density": "air density",
    "scene.noise": "the simulator's noise",
    "scene.noise.background_db_spl": "background noise at every mic (simulator)",
    "scene.noise.mic_self_db_spl": "microphone self-noise (simulator)",
    "scene.latency_s": "converter round-trip latency, drive to recording, acoustics excluded (simulator; at "
                       "least its 2.46 ms resampling delay)",
    "scene.loudspeaker_band_hz": "corners of the loudspeakers' second-order high-pass and low-pass (simulator)",
    "scene.loudspeaker": "the driver of every source (loudspeakers and primary) in its closed box: a second-order "
                         "high-pass at its resonance with its Q, in place of `loudspeaker_band_hz`'s lower corner "
                         "(simulator; calibration measures paths that include it)",
    "scene.loudspeaker.resonance_hz": "the closed box's resonance (below the top of `scene.band_hz`)",
    "scene.loudspeaker.q": "its total Q (a closed box: 0.5 to 1.2 in practice, R. H. Small, JAES 20, 1972)",
    "scene.loudspeaker_pa_at_1m": "peak pressure at 1 m in free field for a full-scale drive (simulator)",
    "scene.loudspeaker_thd": "every loudspeaker's 2nd and 3rd harmonics of a full-scale sine, each relative to it, "
                             "falling with the drive (simulator)",
    "scene.mic_full_scale_pa": "peak pressure that reads full scale at a mic (simulator)",
    "scene.gain_spread_db": "loudspeaker and mic gains differ from nominal by up to this (simulator)",
    "scene.seed": "seed of the gains and the noise (simulator)",
    "scene.reference_mic": "[x, y, z] of the reference mic of `control.reference: acoustic` (one more receiver of "
                           "the scene, on `channels.reference`)",
    "scene.floor": "a rigid infinite plane under the scene (a lab's floor), exact by the image method: every source "
                   "has its image, the BEM the body's (a body within 1 mm of the floor rests on it); nothing may be "
                   "below it",
    "scene.floor.z": "its height",
    "scene.cabinets": ("every actuator in a rigid closed box (simulator): its driver on the face towards the "
                       "body's centre, the box's depth along the line to it, its width horizontal, the source 1 cm "
                       "in front of the face; the cabinets scatter in both stages (the BEM, with the body and "
                       "without it)", "none: bare sources"),
    "scene.cabinets.size": "the box's [width, height, depth]",
    "scene.primary_cabinet": ("the primary (a point source) in a box, as `scene.cabinets` (its `level_pa` stays "
                              "the bare source's: the box adds its baffle's gain)", "none"),
    "scene.primary_cabinet.size": "the box's [width, height, depth]",
    "scene.between_stages": "what changes in the lab while the body is carried out or in (simulator): its clock is "
                            "the audio played plus `minutes` per move of the body; a run starts where the "
                            "calibration's last take ended",
    "scene.between_stages.minutes": "how long one move of the body takes (someone walks in, carries it, walks out)",
    "scene.between_stages.temperature_c": "how much the air warms per `minutes`, linearly on the clock (negative: "
                                          "it cools)",
    "scene.between_stages.mic_offset_m": "each mic (and the reference mic) is knocked once, at the body's first "
                                         "move, to a random point within this of where it was (seeded), and stays",
    "scene.between_stages.gain_db": "each mic's gain drifts linearly on the clock, by at most this per `minutes` "
                                    "(seeded)",
    "scene.source_model_error": ("how far the source model of an in-situ calibration is off (simulator; seeded, "
                                 "uniform within each bound)", "the keys' defaults"),
    "scene.source_model_error.gain_db": "each loudspeaker's (and the primary's) gain",
    "scene.source_model_error.phase_deg": "... its phase",
    "scene.source_model_error.position_m": "... its acoustic centre's place (in a ball of this radius)",
    "scene.position_error_m": "each mic is this far at most from where the rig says (simulator; in a ball; what an "
                              "in-situ calibration's model gets wrong)",
    "scene.band_hz": "band in which the simulator's paths are exact; computed up to 1.25 times its top",
    "scene.frequency_step_hz": "frequency grid step (paths are then at most 1/step long)",
    "scene.elements_per_wavelength": "BEM mesh density in the band (10 gives about 1 % accuracy, and the paper's 864 "
                                     "elements at 280 Hz); above the band "
                                     "the mesh of its top frequency is kept",
    "scene.solver": "`auto` (series for a sphere, BEM otherwise), `series` or `bem`",
    # position generators: a mapping with one key, in place of a point of scene.inner, outer or actuators
    "arc": "points on a horizontal circle, both ends included (a full circle does not repeat its start)",
    "arc.radius": "radius",
    "arc.count": "how many points",
    "arc.start_deg": "first azimuth",
    "arc.stop_deg": "last azimuth",
    "arc.center": "the circle's centre",
    "contour": "points at `offset` from the body in the plane at height `z`, evenly spaced along the curve "
               "parallel to its cross-section, between two azimuths seen from the body centre",
    "contour.offset": "distance from the body",
    "contour.count": "how many points",
    "contour.z": ("height of the plane", "the body's centre"),
    "contour.start_deg": "first azimuth",
    "contour.stop_deg": "last azimuth",
    "lattice": "a regular grid on a box surface, corners included: nx ny nz - (nx-2)(ny-2)(nz-2) points",
    "lattice.counts": "points along x, y, z [nx, ny, nz]",
    "lattice.offset": ("the lattice's box is the body's grown by this on every side (a box body)",
                       "give offset or size"),
    "lattice.size": ("the lattice's box edges", "give offset or size"),
    "lattice.center": "the lattice's box centre (with size)",
    "lattice.rotation_deg": "the lattice's box rotation [yaw, pitch, roll] (with size)",
}

GENERATOR = re.compile(r"^scene\.(inner|outer|actuators)\.(?=arc|contour|lattice)")


def _normal(key):
    """A key as the reference names it: no list indices; a generator's keys under the generator's name."""
    return GENERATOR.sub("", re.sub(r"\[[^\]]*\]", "", key))


class _Recorder(Reader):
    """A Reader that notes what each check is asked, and the value a key left out of its mapping gets."""

    def __init__(self, source, keys):
        super().__init__(source)
        self.keys = keys
        self.absent = set()  # keys (as read, indices included) their mapping did not give

    def _note(self, key, kind, value, **info):
        entry = self.keys.setdefault(_normal(key), {})
        if re.search(r"\[\d+\]$", key) and entry.get("kinds"):
            return  # an item of a list the entry already describes
        kinds = entry.setdefault("kinds", [])
        if kind not in kinds and not (kind == "number" and "whole number" in kinds):  # integer() calls number()
            kinds.append(kind)
        for k, v in info.items():
            if k in ("low", "high") and k in entry and entry[k] != v:
                entry[f"{k}_varies"] = True
            entry.setdefault(k, v)
        if key in self.absent:
            entry.setdefault("default", value)

    def mapping(self, value, key, required=(), optional=()):
        for k in tuple(required) + tuple(optional):
            entry = self.keys.setdefault(_normal(_join(key, k)), {})
            entry["required"] = entry.get("required", True) and k in required
            if isinstance(value, dict) and k not in value:
                self.absent.add(_join(key, k))
        if key:
            self.keys.setdefault(_normal(key), {})["mapping"] = True
        return super().mapping(value, key, required, optional)

    def name_or_index(self, value, key):
        self._note(key, "text or index", value)
        return super().name_or_index(value, key)

    def string(self, value, key):
        self._note(key, "text", value)
        return super().string(value, key)

    def choice(self, value, key, choices):
        self._note(key, "choice", value, choices=tuple(choices))
        return super().choice(value, key, choices)

    def choice_list(self, value, key, choices):
        self._note(key, "list", value, choices=tuple(choices))
        return super().choice_list(value, key, choices)

    def number(self, value, key, unit, low=None, high=None, open_low=False):
        self._note(key, "number", value, unit=unit, low=low, high=high, open_low=open_low)
        return super().number(value, key, unit, low, high, open_low)

    def integer(self, value, key, unit, low=None, high=None):
        self._note(key, "whole number", value, unit=unit, low=low, high=high)
        return super().integer(value, key, unit, low, high)

    def boolean(self, value, key):
        self._note(key, "true or false", value)
        return super().boolean(value, key)

    def vector(self, value, key, unit, length):
        self._note(key, "[x, y, z]" if length == 3 else "[low, high]", value, unit=unit)
        return super().vector(value, key, unit, length)

    def channel(self, value, key, optional=False):
        self._note(key, "channel", value)
        return super().channel(value, key, optional)

    def channel_list(self, value, key):
        self._note(key, "channels", value)
        return super().channel_list(value, key)

    def positions(self, value, key, body):
        self._note(key, "positions", value, unit="m")
        return super().positions(value, key, body)


def _minimal(backend):
    """The smallest rig the reader takes."""
    data = {"name": "minimal", "backend": backend,
            "channels": {"inner": [1, 2], "outer": [3], "actuators": [1], "primary": 2}}
    if backend == "soundcard":
        data["device"] = {"inputs": 4, "outputs": 2}
    else:
        data["scene"] = {"inner": [[0.5, 0, 0], [0, 0.5, 0]], "outer": [[2, 0, 0]], "actuators": [[1, 0, 0]],
                         "primary": {"point": [4, 0, 0]}}
    return data


def _examples():
    """Rigs that together give every key a value, and leave every optional key out at least once."""
    sphere = _minimal("sim")
    sphere["scene"].update(body={"shape": "sphere", "radius": 0.2, "center": [0, 0, 0], "rotation_deg": 0},
                           inner={"arc": {"radius": 0.4, "count": 2, "start_deg": 0, "stop_deg": 90,
                                          "center": [0, 0, 0]}},
                           reference_mic=[3, 1, 0], band_hz=[50, 600])
    sphere["channels"]["reference"] = 4
    sphere["device"] = {"name": "sim", "latency": 0.01, "full_scale_v": 2.0,
                        "mic_sensitivity": {1: "-30 dBFS", 2: "10 mV/Pa", 3: -26}}
    sphere["control"] = {"path_taps": 8, "band_hz": [50, 400]}
    sphere["calibration"] = {"band_hz": [60, 500], "temperature_c": 20, "lambda": 1e-3,
                             "stages": ["present", "removed", "present"]}
    box = _minimal("sim")
    box["scene"].update(body={"shape": "box", "size": [0.4, 0.3, 0.2], "rotation_deg": [10, 0, 0]},
                        inner={"contour": {"offset": 0.1, "count": 2, "z": 0, "start_deg": -10, "stop_deg": 10}},
                        outer={"lattice": {"offset": 1.0, "counts": [2, 2, 2]}},
                        actuators={"lattice": {"size": [2, 2, 2], "counts": [2, 2, 2], "center": [0, 0, 0],
                                               "rotation_deg": [0, 0, 0]}},
                        primary={"plane_wave": {"from_azimuth_deg": 0, "from_elevation_deg": 0}},
                        floor={"z": -3.0}, loudspeaker={"resonance_hz": 80.0, "q": 0.9},
                        between_stages={"minutes": 5, "temperature_c": 0.5, "mic_offset_m": 0.005, "gain_db": 0.2})
    box["channels"].update(outer=["3-10"], actuators=["1-8"], primary=9)
    cylinder = _minimal("sim")
    cylinder["scene"]["body"] = {"shape": "cylinder", "radius": 0.1, "length": 0.5, "caps": "round"}
    cylinder["scene"]["between_stages"] = {"minutes": 10}
    cylinder["scene"].update(cabinets={"size": [0.1, 0.15, 0.12]}, primary_cabinet={"size": [0.2, 0.3, 0.25]})
    flat = _minimal("sim")
    flat["scene"]["body"] = {"shape": "cylinder", "radius": 0.1, "length": 0.5}
    from .bundled import rigs_dir

    mesh = _minimal("sim")  # the hull-model rig's hull (1.07 m along x, 0.13 m across)
    mesh["scene"]["body"] = {"shape": "mesh", "file": str(rigs_dir() / "meshes" / "suboff-1to4.stl"), "units": "mm"}
    mesh["scene"]["inner"] = [[0, 0.5, 0], [0.2, 0.5, 0]]
    defaults = _minimal("sim")  # generators and a plane wave with their optional keys left out
    defaults["scene"].update(body={"shape": "box", "size": [0.4, 0.3, 0.2]},
                             inner={"contour": {"offset": 0.1, "count": 2}},
                             actuators={"lattice": {"size": [2, 2, 2], "counts": [2, 2, 2]}},
                             outer={"arc": {"radius": 2.0, "count": 1}}, primary={"plane_wave": {}})
    defaults["channels"].update(actuators=["1-8"], primary=9)
    defaults["control"] = {"frequency_hz": [140, 280], "step": 0.1, "leakage": 0.0}
    wall = _minimal("sim")  # the room on the +x side of the plane x = -1
    wall["scene"]["body"] = {"shape": "wall", "point": [-1, 0, 0], "normal": [1, 0, 0],
                             "absorber": {"flow_resistivity_pa_s_m2": 10000, "thickness_m": 0.1}}
    wall["scene"].update(source_model_error={"gain_db": 0.2, "phase_deg": 2, "position_m": 0.02},
                         position_error_m=0.01)
    wall["calibration"] = {"separation": "in_situ", "source_model": {"gain_db": 0.2, "phase_deg": 2, "path_m": 0.03}}
    return [_minimal("sim"), _minimal("soundcard"), sphere, box, cylinder, flat, mesh, wall, defaults]


def schema():
    """Every key the reader accepts: ``{key: {kinds, unit, low, high, choices, required, mapping, default}}``."""
    keys = {}
    for data in _examples():
        rig_module.from_dict(data, "<reference>", reader=lambda source: _Recorder(source, keys))
    return keys


def check(keys=None):
    """The keys the reader accepts and those :data:`MEANINGS` explains: a list of what differs (empty if none)."""
    keys = schema() if keys is None else keys
    problems = [f"{k}: the reader accepts it and MEANINGS does not say what it is for" for k in keys
                if k and k not in MEANINGS]
    problems += [f"{k}: in MEANINGS, and the reader does not accept it" for k in MEANINGS if k not in keys]
    problems += [f"{k}: no example rig gives it a value" for k, e in keys.items()
                 if k and not e.get("kinds") and not e.get("mapping")]
    return problems


def _range(e):
    low = None if e.get("low") is None else f"{e['low']:g}"
    high = None if e.get("high") is None else "the rig's" if e.get("high_varies") else f"{e['high']:g}"
    if low is None and high is None:
        return ""
    if high is None:
        return f"{'>' if e.get('open_low') else '>='} {low}"
    if low is None:
        return f"<= {high}"
    return f"{low} {'<' if e.get('open_low') else '<='} . <= {high}"


def _default(k, e):
    meaning = MEANINGS.get(k)
    if isinstance(meaning, tuple):
        return meaning[1]
    if e.get("required"):
        return "required"
    if e.get("mapping") and not e.get("kinds"):
        return ""
    if e.get("default") is None:
        return "none"
    d = e["default"]
    return f"`{str(d).lower() if isinstance(d, bool) else d!r}`" if isinstance(d, (bool, str)) and not d \
        else f"`{str(d).lower() if isinstance(d, bool) else d}`"


def _kind(e):
    kinds = []
    for kind in e.get("kinds", []) or (["mapping"] if e.get("mapping") else []):
        if kind == "choice":
            kind = ", ".join(f"`{c}`" for c in e["choices"])
        kinds.append(kind)
    return " or ".join(kinds)


def _row(k, e):
    meaning = MEANINGS.get(k, "")
    meaning = meaning[0] if isinstance(meaning, tuple) else meaning
    return f"| `{k}` | {_kind(e)} | {e.get('unit') or ''} | {_range(e)} | {_default(k, e)} | {meaning} |"


def markdown():
    """The reference tables (Markdown): the rig's keys, then the position generators'."""
    keys = schema()
    problems = check(keys)
    if problems:
        raise ValueError("the rig reference is out of date: " + "; ".join(problems))
    head = ["| key | type | unit | range | default | what it is for |", "|---|---|---|---|---|---|"]
    gens = ("arc", "contour", "lattice")
    order = list(MEANINGS)
    rig_rows = [_row(k, keys[k]) for k in order if k.split(".")[0] not in gens]
    gen_rows = [_row(k, keys[k]) for k in order if k.split(".")[0] in gens]
    return "\n".join(head + rig_rows + ["", "Position generators (each a mapping with one key, in place of a point "
                                        "of `scene.inner`, `scene.outer` or `scene.actuators`):", ""]
                     + head + gen_rows) + "\n"
