"""The calibration at another air temperature: its FRFs warped, T(f; c') = T(f c / c'; c), the paths fitted on
them; against a calibration measured at that temperature on the simulator."""

import copy
from dataclasses import replace

import numpy as np
import pytest
import yaml

from anc_audio import monitor
from anc_audio import rig as rigs
from anc_audio.backends import events as ev
from anc_audio.backends import open_backend
from anc_audio.calibration import calibrate, paths, store
from anc_audio.errors import CalibrationError
from anc_audio.rig import speed_of_sound
from conftest import SPHERE_RIG


@pytest.fixture(scope="module")
def two_temperatures(tmp_path_factory):
    """The sphere rig calibrated at 20 degC (the scene's air) and, the simulator's air warmed, at 40 degC (on
    this small rig 10 degC moves the reduction by less than a dB: 20 degC makes the test's point)."""
    tmp = tmp_path_factory.mktemp("temperature")
    d = copy.deepcopy(SPHERE_RIG)
    d["calibration"] = {"sweep_s": 1.0, "tail_s": 0.3}
    rig = rigs.from_dict(d, str(tmp / "sphere-test.yaml"))
    backend = open_backend(rig, cache_dir=tmp)
    c20 = calibrate(rig, backend, tmp / "c20", figures=False, say=lambda line: None)
    backend.simulator.set_temperature(40.0)
    c40 = calibrate(rig, backend, tmp / "c40", figures=False, say=lambda line: None, temperature_c=40.0)
    return rig, c20, c40, tmp


def test_the_calibration_keeps_its_temperature(two_temperatures):
    rig, c20, c40, tmp = two_temperatures
    assert (c20.temperature_c, c40.temperature_c) == (20.0, 40.0)  # the simulator's air; then as told
    assert store.load(tmp / "c40", rig).temperature_c == 40.0
    with pytest.raises(CalibrationError, match=r"^the calibration does not say at what temperature it was "
                                               r"measured: calibrate with --temperature \(or "
                                               r"calibration.temperature_c in the rig\)$"):
        paths.at_temperature(replace(c20, temperature_c=None), 30.0)


def test_warped_frfs_are_those_measured_at_the_new_temperature(two_temperatures):
    rig, c20, c40, _ = two_temperatures
    i = c20.f0_index
    ratio = speed_of_sound(20.0) / speed_of_sound(40.0)
    for name in ("present", "removed"):
        before, after = c20.stages[name].frf[i], c40.stages[name].frf[i]
        warped = paths.warp(c20.stages[name], ratio, 280.0).frf[i]
        assert np.linalg.norm(before - after) / np.linalg.norm(after) > 0.2
        assert np.linalg.norm(warped - after) / np.linalg.norm(after) < 0.03
    np.testing.assert_allclose(paths.warp(c20.stages["present"], 1.0, 280.0).frf, c20.stages["present"].frf,
                               rtol=1e-12, atol=1e-15)  # no change at the same speed of sound


def test_run_told_the_temperature_controls_as_a_calibration_measured_at_it(two_temperatures):
    """The air at 40 degC from the start: the 20 degC calibration loses more than a dB, warped to 40 degC it is
    within 1 dB of the calibration measured at 40 degC."""
    rig, c20, c40, tmp = two_temperatures
    (tmp / "events.yaml").write_text(yaml.safe_dump([{"at_s": 0.0, "event": "temperature", "celsius": 40}]))

    def truth(cal):
        res = monitor.run(rig, open_backend(rig, cache_dir=tmp), cal, duration_s=20.0, before_s=2.0,
                          display=False, events=ev.load(tmp / "events.yaml", rig))
        return res.summary["reduction_db"]["truth_mean"], res.summary

    warped, s = truth(paths.at_temperature(c20, 40.0))
    matched, _ = truth(c40)
    stale, stale_summary = truth(c20)
    print(f"truth: warped {warped:.2f}, measured at 40 degC {matched:.2f}, stale {stale:.2f} dB")
    assert abs(warped - matched) <= 1.0 and stale < matched - 1.0
    assert s["temperature_c"] == 40.0 and s["health"]["warnings"] == []
    assert "the speed of sound changed" in stale_summary["health"]["warnings"][0]["cause"]


def test_a_wrong_temperature_is_refused_in_one_line(two_temperatures, capsys):
    from anc_audio import cli

    rig, c20, _, tmp = two_temperatures
    for argv in (["run", "x", "--temperature", "500"], ["calibrate", "x", "--temperature", "hot"]):
        with pytest.raises(SystemExit):
            cli.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert "anc-audio: error: run: argument --temperature: 500 degC is not an air temperature (-50 to 60)" in err
    assert "anc-audio: error: calibrate: argument --temperature: 'hot' is not a number of degC" in err
    meta = tmp / "c20" / "calibration.yaml"
    text = meta.read_text()
    meta.write_text(text.replace("temperature_c: 20.0", "temperature_c: warm"))
    try:
        with pytest.raises(CalibrationError, match=r"calibration.yaml: temperature_c: 'warm' is not an air "
                                                   r"temperature in degC \(-50 to 60\): correct it, or set it to "
                                                   r"null$"):
            store.load(tmp / "c20", rig)
    finally:
        meta.write_text(text)
