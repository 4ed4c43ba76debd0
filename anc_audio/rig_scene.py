"""A rig file's scene: the physics of a simulated rig (the body, where every transducer is, the primary, the
medium, a floor, cabinets, the lab's drift between stages, how far the source model is off), as frozen
dataclasses, and its reader (:func:`read_scene`), which checks every value and every place against the others
(a mic inside the body, below the floor, on a source; cabinets that collide) in one line naming its key.

:mod:`anc_audio.rig` reads the rest of the file and calls this for its ``scene`` section.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import geometry, mesh_files
from ._schema import defaults
from .acoustics import cabinets
from .errors import RigError
from .geometry import Body


def speed_of_sound(temperature_c):
    """Speed of sound in air in m/s, c = 331.3 + 0.606 T."""
    return 331.3 + 0.606 * temperature_c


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


# the physical ranges of a source model's errors and tolerances (each key: its unit and largest value)
MODEL_LIMITS = {"gain_db": ("dB", 6.0), "phase_deg": ("deg", 90.0), "position_m": ("m", 0.5), "path_m": ("m", 0.5)}


def read_model(r, data, key, cls):
    """scene.source_model_error or calibration.source_model: a mapping of the dataclass `cls`'s fields, each at
    least 0 (its default where left out)."""
    names = tuple(cls.__dataclass_fields__)
    d = r.mapping(data, key, optional=names)
    get = defaults(d, cls)
    return cls(*(r.number(get(n), f"{key}.{n}", MODEL_LIMITS[n][0], low=0.0, high=MODEL_LIMITS[n][1])
                 for n in names))


def read_scene(r, data, channels):
    """The scene section (`r` a :class:`~anc_audio._schema.Reader`; `channels` the rig's, whose counts the
    positions must match): a :class:`Scene`, every value checked."""
    d = r.mapping(data, "scene", required=("inner", "outer", "actuators", "primary"),
                  optional=("body", "temperature_c", "density", "noise", "latency_s", "band_hz",
                            "frequency_step_hz", "elements_per_wavelength", "solver", "loudspeaker_band_hz",
                            "loudspeaker_pa_at_1m", "loudspeaker_thd", "mic_full_scale_pa", "gain_spread_db",
                            "seed", "reference_mic", "floor", "loudspeaker", "between_stages", "cabinets",
                            "primary_cabinet", "source_model_error", "position_error_m"))
    get = defaults(d, Scene)  # a key's value, else the dataclass's own default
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
    noise_get = defaults(n, Noise)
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
        source_model_error=read_model(r, d.get("source_model_error") or {}, "scene.source_model_error", ModelError),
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
    get = defaults(d, Primary)  # a key's value, else the dataclass's own default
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
