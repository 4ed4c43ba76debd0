"""Rig files: the bundled rigs, and one test per class of bad input, asserting the message."""

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from anc_audio import rig
from anc_audio.errors import RigError

RIGS = Path(__file__).resolve().parent.parent / "rigs"
C_280 = rig.speed_of_sound(20.0) / 280.0  # wavelength at 280 Hz, m


@pytest.fixture(params=sorted(p.stem for p in RIGS.glob("*.yaml")))
def bundled(request):
    return rig.load(RIGS / f"{request.param}.yaml")


def test_bundled_rigs_load_and_describe_themselves(bundled):
    assert bundled.name and bundled.description
    assert len(bundled.hash()) == 64
    if bundled.scene is not None:
        sc = bundled.scene
        for g in ("inner", "outer", "actuators"):
            assert len(getattr(sc, g)) == len(getattr(bundled.channels, g))
            assert np.all(sc.body.distance(getattr(sc, g)) > 0)


@pytest.mark.parametrize("name, counts", [
    ("paper-config1", (54, 324, 302)),
    ("paper-config2", (54, 58, 56)),
    ("paper-config3", (18, 16, 14)),
])
def test_paper_configurations_have_the_papers_counts(name, counts):
    r = rig.load(RIGS / f"{name}.yaml")
    assert (len(r.scene.inner), len(r.scene.outer), len(r.scene.actuators)) == counts
    assert r.scene.body.size == (1.56, 0.94, 0.5)


def test_config3_order_outward_and_plane():
    sc = rig.load(RIGS / "paper-config3.yaml").scene
    d = {g: sc.body.distance(getattr(sc, g)) for g in ("inner", "actuators", "outer")}
    assert d["inner"].max() < d["actuators"].min() and d["actuators"].max() < d["outer"].min()
    for g in ("inner", "outer", "actuators"):
        pts = getattr(sc, g)
        assert np.allclose(pts[:, 2], 0.0)
        assert np.all(pts[:, 0] > 0)  # bright zone, facing the primary on +x
    assert sc.primary.kind == "point" and sc.primary.position[0] > 3.0


def _max_neighbour_spacing(pts):
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return d.min(axis=1).max()


def test_config1_sensors_and_actuators_at_most_a_third_of_a_wavelength_apart():
    sc = rig.load(RIGS / "paper-config1.yaml").scene
    for g in ("inner", "outer", "actuators"):
        assert _max_neighbour_spacing(getattr(sc, g)) <= C_280 / 3, g


# ---- bad input: every class of mistake gives a one-line message naming file and key ----

@pytest.fixture
def base():
    return yaml.safe_load((RIGS / "paper-config3.yaml").read_text())


def _load(tmp_path, data):
    path = tmp_path / "x.yaml"
    path.write_text(yaml.safe_dump(data))
    return rig.load(path), path


def _error(tmp_path, data):
    with pytest.raises(RigError) as info:
        _load(tmp_path, data)
    msg = str(info.value)
    assert "\n" not in msg
    return msg.replace(str(tmp_path / "x.yaml"), "x.yaml")


def test_unknown_key_is_named_with_a_suggestion(tmp_path, base):
    base["control"]["frequncy_hz"] = base["control"].pop("frequency_hz")
    assert _error(tmp_path, base) == ("x.yaml: control.frequncy_hz: unknown key 'frequncy_hz' (did you mean "
                                      "'frequency_hz'?)")


def _all_key_paths(d, prefix=()):
    for k, v in d.items():
        yield prefix + (k,)
        if isinstance(v, dict):
            yield from _all_key_paths(v, prefix + (k,))


def test_every_misspelt_key_is_rejected(tmp_path, base):
    paths = list(_all_key_paths(base))
    assert len(paths) > 30
    for path in paths:
        data = copy.deepcopy(base)
        node = data
        for k in path[:-1]:
            node = node[k]
        node[path[-1] + "x"] = node.pop(path[-1])
        msg = _error(tmp_path, data)
        assert f"unknown key '{path[-1]}x'" in msg, (path, msg)
        assert msg.startswith("x.yaml: " + ".".join(path[:-1] + (path[-1] + "x",)))


def test_missing_required_key(tmp_path, base):
    del base["channels"]["outer"]
    assert _error(tmp_path, base) == "x.yaml: channels.outer: missing required key"


def test_wrong_type(tmp_path, base):
    base["device"]["blocksize"] = "big"
    assert _error(tmp_path, base) == "x.yaml: device.blocksize: expected a whole number of frames, got str 'big'"


def test_value_out_of_range_quotes_the_unit(tmp_path, base):
    base["scene"]["temperature_c"] = 300
    assert _error(tmp_path, base) == "x.yaml: scene.temperature_c: 300 degC must be at most 60 degC"
    base["scene"]["temperature_c"] = 20
    base["control"]["frequency_hz"] = 700
    assert _error(tmp_path, base) == ("x.yaml: control.frequency_hz: 700 Hz is above the controller's pass band "
                                      "(0.4 x the control rate: 480 Hz)")


def test_control_rate_must_divide_the_device_rate(tmp_path, base):
    base["control"]["rate_hz"] = 1100
    assert _error(tmp_path, base) == "x.yaml: control.rate_hz: 1100 Hz does not divide the device rate 48000 Hz"


def test_channel_used_twice(tmp_path, base):
    base["channels"]["reference"] = 5
    assert _error(tmp_path, base) == "x.yaml: channels.reference: input channel 5 is already used by channels.inner[4]"


def test_channel_beyond_the_device(tmp_path, base):
    base["device"]["inputs"] = 32
    assert _error(tmp_path, base) == ("x.yaml: channels.outer[14]: input channel 33 is beyond the device's "
                                      "32 input channels")


def test_channel_numbers_start_at_one(tmp_path, base):
    base["channels"]["actuators"] = [0, 1, 2]
    assert _error(tmp_path, base) == ("x.yaml: channels.actuators[0]: channel 0 does not exist: channels are "
                                      "numbered from 1")


def test_bad_channel_range(tmp_path, base):
    base["channels"]["inner"] = ["18-1"]
    assert _error(tmp_path, base) == "x.yaml: channels.inner[0]: '18-1' is not a channel range like '1-18'"


def test_transducer_inside_the_body(tmp_path, base):
    base["scene"]["outer"] = [[0.1, 0, 0]] + [[3.0, 0.1 * i, 0] for i in range(15)]
    assert _error(tmp_path, base) == "x.yaml: scene.outer[0]: position (0.1, 0, 0) m lies inside the body"
    base["scene"]["outer"] = [[3.0, 0.1 * i, 0] for i in range(15)] + [[0.5, 0.2, -0.1]]
    assert _error(tmp_path, base) == "x.yaml: scene.outer[15]: position (0.5, 0.2, -0.1) m lies inside the body"


def test_primary_inside_the_body(tmp_path, base):
    base["scene"]["primary"]["point"] = [0, 0, 0]
    assert _error(tmp_path, base) == "x.yaml: scene.primary.point: position (0, 0, 0) m lies inside the body"


def test_position_count_differs_from_channel_count(tmp_path, base):
    base["scene"]["actuators"]["contour"]["count"] = 13
    assert _error(tmp_path, base) == "x.yaml: scene.actuators: 13 positions for 14 channels in channels.actuators"


def test_generator_errors(tmp_path, base):
    base["scene"]["inner"] = {"spiral": {"count": 18}}
    assert _error(tmp_path, base) == ("x.yaml: scene.inner.spiral: unknown key 'spiral' "
                                      "(allowed: arc, contour, lattice)")
    base["scene"]["inner"] = {"lattice": {"offset": 0.1, "counts": [3, 3]}}
    assert _error(tmp_path, base) == ("x.yaml: scene.inner.lattice.counts: expected three point counts "
                                      "[nx, ny, nz], got list [3, 3]")


def test_body_errors(tmp_path, base):
    base["scene"]["body"] = {"shape": "torus"}
    assert _error(tmp_path, base) == ("x.yaml: scene.body.shape: 'torus' is not one of: none, sphere, box, cylinder, "
                                      "mesh, wall")
    base["scene"]["body"] = {"shape": "box", "size": [1.56, -0.94, 0.5]}
    assert _error(tmp_path, base) == "x.yaml: scene.body.size: (1.56, -0.94, 0.5) m: every edge must be positive"
    base["scene"]["body"] = {"shape": "sphere", "size": [1, 1, 1]}
    assert _error(tmp_path, base) == "x.yaml: scene.body.size: a sphere takes radius, not size"


def test_simulated_rig_needs_a_scene(tmp_path, base):
    del base["scene"]
    assert _error(tmp_path, base) == "x.yaml: scene: a simulated rig needs a scene"


def test_soundcard_rig_states_its_channel_counts(tmp_path, base):
    base["backend"] = "soundcard"
    del base["scene"]
    assert _error(tmp_path, base) == ("x.yaml: device.inputs: missing: a sound-card rig states its device's "
                                      "channel count")


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(RigError, match=r"nope.yaml: cannot read rig file: No such file or directory"):
        rig.load(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(RigError, match=r"bad.yaml: not valid YAML at line 2"):
        rig.load(bad)
    bad.write_text("- just\n- a list\n")
    with pytest.raises(RigError, match=r"bad.yaml: expected a mapping of keys, got list"):
        rig.load(bad)


def test_hash_follows_geometry_and_nothing_else(tmp_path, base):
    a, _ = _load(tmp_path, base)
    b, _ = _load(tmp_path, copy.deepcopy(base))
    assert a.hash() == b.hash()
    base["description"] = "moved to another room"
    assert _load(tmp_path, base)[0].hash() == a.hash()
    base["scene"]["outer"]["contour"]["offset"] = 1.01
    c, _ = _load(tmp_path, base)
    assert c.hash() != a.hash()


def test_lattice_count_formula_matches_the_generator():
    from anc_audio import geometry

    for counts in ((5, 4, 3), (9, 8, 8), (12, 8, 5), (2, 2, 2), (1, 3, 3)):
        assert len(geometry.lattice((1.0, 1.0, 1.0), counts)) == geometry.lattice_count(counts)


def test_the_reference_states_the_defaults_the_dataclasses_hold():
    """One source of defaults: the dataclasses. The rig reference (docs/rig-files.md, made by
    anc_audio.rig_reference from the reader itself) gives every settings field's own default, and has a row
    for every field."""
    from anc_audio import rig as rigs
    from anc_audio import rig_reference

    keys = rig_reference.schema()
    classes = {"device": rigs.Device, "control": rigs.Control, "safety": rigs.Safety,
               "calibration": rigs.CalibrationSettings, "scene": rigs.Scene, "scene.noise": rigs.Noise,
               "scene.primary": rigs.Primary}
    renamed = {("calibration", "lam"): "lambda"}
    skip = {("scene", n) for n in ("body", "inner", "outer", "actuators", "primary", "noise")} | {
        ("scene.primary", n) for n in ("kind", "position", "direction")} | {("control", "tones"), ("control", "source")}
    checked = 0
    for section, cls in classes.items():
        for name, f in cls.__dataclass_fields__.items():
            if (section, name) in skip:
                continue  # mappings of their own, generator keys, or a list form of another key
            key = f"{section}.{renamed.get((section, name), name)}"
            assert key in keys, f"the reference has no row for {key}"
            if f.default in (None, ()) or isinstance(rig_reference.MEANINGS[key], tuple):
                continue  # no default, or one said in words ("the scene's band", "sim: the highest input used")
            default = keys[key].get("default", "no default recorded")
            assert (list(f.default) if isinstance(f.default, tuple) else f.default) == default, (key, default)
            checked += 1
    assert checked >= 40


def test_an_update_shorter_than_the_tones_beat_period_is_a_caution(tmp_path, base):
    """Allowed, and said by check and run: an update block that holds part of the closest tones' beat, where the
    tone-wise preconditioner runs."""
    from anc_audio.report import cautions

    base["control"]["frequency_hz"] = [140, 280, 300]  # 20 Hz apart: 60 control samples at 1200 Hz
    base["control"]["update"] = 32
    r, path = _load(tmp_path, base)
    assert r.control.beat == (280, 300, 60)
    assert cautions(r) == [f"{path}: control.update 32 is shorter than the tones' beat period (280 and 300 Hz, 20 Hz "
                           "apart: 60 control samples at 1200 Hz): an update block then holds part of a beat, the "
                           "tones' cross terms do not cancel in its gradient, the preconditioner scales them up on "
                           "weak modes, and one may drift; an update of 60 or more holds a whole beat"]
    base["control"]["algorithm"] = "felms"  # the plain FELMS: no tone-wise preconditioner to scale them up
    assert cautions(_load(tmp_path, base)[0]) == []
    base["control"]["algorithm"] = "auto"
    base["control"]["update"] = 60
    assert cautions(_load(tmp_path, base)[0]) == []
    base["control"]["frequency_hz"] = 280  # one tone: no beat
    base["control"]["update"] = 32
    r, _ = _load(tmp_path, base)
    assert r.control.beat is None and cautions(r) == []
    for name in ("paper-config3-harmonics", "active-wall"):  # the bundled tones' rigs hold their beats
        assert cautions(rig.load(RIGS / f"{name}.yaml")) == []
