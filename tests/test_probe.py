"""`anc-audio probe`: levels, wiring and sensitivities, read from the simulator as from a lab's interface."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from anc_audio.backends import open_backend
from anc_audio.errors import RigError
from anc_audio.probe import expected_first, probe


def _wired(r, **channels):
    """The rig as the cables really run: `r` with some channel lists changed (the simulator follows these)."""
    return dataclasses.replace(r, channels=dataclasses.replace(r.channels, **channels))


def _quiet(_message):
    return None


def test_a_rig_wired_as_its_file_says_probes_clean(make_rig, scene_cache):
    r = make_rig()
    s = probe(r, open_backend(r, cache_dir=scene_cache), prompt=_quiet)
    assert s["mismatches"] == [] and s["faults"] == []
    assert [w["output"] for w in s["wiring"]] == [1, 2, 3, 4]
    for w in s["wiring"][:3]:  # every actuator heard first at one of its nearest mics, with + polarity
        assert set(w["first"]) & set(expected_first(r)[w["output"]][0]), w
        assert all(h["polarity"] == 1 for h in w["heard"] if h["role"] != "unused")
    assert s["wiring"][3]["first"] == [8]  # the primary: its loopback on the reference first
    # the round trip is the simulator's latency plus one block of the loopback stream
    latency = r.scene.latency_s + r.device.blocksize / r.device.samplerate_hz
    assert s["round_trip_s"] == pytest.approx(latency, abs=2 / r.device.samplerate_hz)
    # delays of an actuator: the round trip plus the distance over the speed of sound (the onset of a
    # band-limited response lags a wavefront a little: 0.2 ms at most here)
    pos = np.concatenate([r.scene.inner, r.scene.outer])
    for a, w in enumerate(s["wiring"][:3]):
        for h in w["heard"]:
            if h["input"] <= 7:
                d = np.linalg.norm(pos[h["input"] - 1] - r.scene.actuators[a])
                assert h["delay_s"] - s["round_trip_s"] == pytest.approx(d / r.scene.speed_of_sound, abs=2e-4)
    levels = [e["floor_dbfs"] for e in s["inputs"][:7]]
    assert all(-120 < v < -60 for v in levels)  # the simulator's background and self-noise


def test_swapped_loudspeaker_cables_are_named_with_the_actuator_they_sound_like(make_rig, scene_cache):
    r = make_rig()
    s = probe(r, open_backend(_wired(r, actuators=(3, 2, 1)), cache_dir=scene_cache), prompt=_quiet)
    assert s["mismatches"] == [
        "output 1 is heard first at input 3; in the rig, actuator 1's nearest mic is input 1 (inner) (it sounds "
        "like actuator 3: are two cables swapped?)",
        "output 3 is heard first at input 1; in the rig, actuator 3's nearest mic is input 3 (inner) (it sounds "
        "like actuator 1: are two cables swapped?)"]


def test_swapped_mic_cables_are_named_by_the_places_their_delays_fit(make_rig, scene_cache):
    r = make_rig()
    s = probe(r, open_backend(_wired(r, inner=(7, 2, 3, 4), outer=(5, 6, 1)), cache_dir=scene_cache), prompt=_quiet)
    assert len(s["mismatches"]) == 2, s["mismatches"]
    assert s["mismatches"][0].startswith("input 1 (inner) hears the loudspeakers as the mic of input 7 (outer) should")
    assert s["mismatches"][1].startswith("input 7 (outer) hears the loudspeakers as the mic of input 1 (inner) should")
    assert s["mismatches"][0].endswith("are two mic cables swapped?")


def test_dead_stuck_and_clipping_inputs_are_named_by_channel_and_role(make_rig, scene_cache):
    r = make_rig()
    backend = open_backend(r, cache_dir=scene_cache)
    sim = backend.simulator
    sim.inject_fault("dead_mic", channel=2, noise_dbfs=-130)  # a preamp's hiss and no mic
    sim.inject_fault("stuck_mic", channel=6)
    sim.inject_fault("clipping", channel=5, gain_db=60)
    s = probe(r, backend, prompt=_quiet)
    got = {(f["channel"], f["role"], f["kind"]) for f in s["faults"]}
    assert got == {(2, "inner", "dead"), (6, "outer", "stuck"), (5, "outer", "clipping")}


def test_a_dead_reference_loopback_is_named(make_rig, scene_cache):
    r = make_rig()
    backend = open_backend(r, cache_dir=scene_cache)
    backend.simulator.inject_fault("dead_mic", channel=8)
    s = probe(r, backend, prompt=_quiet)
    assert {(f["channel"], f["role"], f["kind"]) for f in s["faults"]} == {(8, "reference", "dead")}


def test_the_calibrator_reads_each_mics_sensitivity(make_rig, scene_cache):
    r = make_rig()
    backend = open_backend(r, cache_dir=scene_cache)
    prompts = []
    s = probe(r, backend, prompt=prompts.append, calibrator_db=94.0)
    sens = s["sensitivity"]["mic_sensitivity"]
    true = 20 * np.log10(backend.simulator.mic_scale)  # full scale per Pa: the RMS reading of 1 Pa RMS
    assert list(sens) == list(r.channels.inner + r.channels.outer)
    assert np.allclose(list(sens.values()), true, atol=0.05)
    assert "Hold the 94 dB SPL calibrator on input 5 (outer), then press Enter" in prompts
    # a 114 dB SPL calibrator on these mics clips them: named, not measured
    s = probe(r, backend, prompt=_quiet, calibrator_db=114.0)
    assert s["sensitivity"]["mic_sensitivity"] == {}
    assert "input 1 clips with the 114 dB SPL calibrator" in s["sensitivity"]["notes"][0]


def test_levels_read_in_db_spl_with_the_rigs_sensitivities(make_rig, scene_cache):
    r = make_rig(device__mic_sensitivity=-20.0)
    s = probe(r, open_backend(r, cache_dir=scene_cache), prompt=_quiet)
    for e in s["inputs"][:7]:
        assert e["rms_db_spl"] == pytest.approx(e["rms_dbfs"] + 20 + 94, abs=1e-3)
    assert s["inputs"][7]["rms_db_spl"] is None  # the reference is no mic


@pytest.mark.parametrize("value, message", [
    (-20.0, None),
    ("-26 dBFS", None),
    (0.0, "device.mic_sensitivity: 0 dBFS: 94 dB SPL would read at or above full scale; give the level in dBFS "
          "(below 0) or the sensitivity in V/Pa or mV/Pa"),
    ("12 mV/Pa", "device.mic_sensitivity: '12 mV/Pa': a sensitivity in mV/Pa needs device.full_scale_v (the input "
                 "voltage, peak, that reads full scale) to be read in dBFS"),
    ("loud", "device.mic_sensitivity: 'loud': expected a number with its unit: dBFS (the level 94 dB SPL "
             "reads), V/Pa or mV/Pa"),
    ({9: -20}, "device.mic_sensitivity[9]: 9 is not the input channel of a mic (inner or outer) of this rig"),
])
def test_mic_sensitivity_is_checked(make_rig, tmp_path, value, message):
    if message is None:
        r = make_rig(device__mic_sensitivity=value)
        assert r.device.sensitivity_dbfs(3) == float(str(value).split()[0])
        return
    with pytest.raises(RigError) as exc:
        make_rig(device__mic_sensitivity=value)
    assert str(exc.value) == f"{tmp_path / 'sphere-test.yaml'}: {message}"


def test_a_sensitivity_in_volts_per_pascal_needs_the_full_scale_voltage(make_rig):
    r = make_rig(device__mic_sensitivity={1: "50 mV/Pa", 5: "0.01 V/Pa"}, device__full_scale_v=1.0)
    assert r.device.sensitivity_dbfs(1) == pytest.approx(20 * np.log10(0.05), abs=1e-3)
    assert r.device.sensitivity_dbfs(5) == pytest.approx(-40.0, abs=1e-3)
    assert r.device.sensitivity_dbfs(2) is None


def test_a_calibration_does_not_depend_on_the_mics_sensitivities(make_rig):
    from anc_audio.calibration.matching import check_rig, rig_key

    check_rig(rig_key(make_rig()), make_rig(device__mic_sensitivity=-30.0), "cal")  # no error


def test_a_calibration_matches_its_rig_to_the_last_bits_of_a_position_not_to_a_micrometre(make_rig):
    """Positions made through trigonometry differ in their last bits from one CPU to another: a calibration
    carried to another computer still matches; a position off by a micrometre does not."""
    import copy

    from anc_audio.calibration.matching import check_rig, rig_key
    from anc_audio.errors import CalibrationError

    r = make_rig()
    key = copy.deepcopy(rig_key(r))
    x = key["scene"]["inner"][0][0]
    key["scene"]["inner"][0][0] = float(np.nextafter(x, np.inf))
    check_rig(key, r, "cal")  # no error
    key["scene"]["inner"][0][0] = x + 1e-6
    with pytest.raises(CalibrationError, match=r"^cal: calibrated with scene\.inner = "):
        check_rig(key, r, "cal")


def test_probe_command_prints_the_tables_and_writes_json(tmp_path):
    import yaml

    from conftest import SPHERE_RIG

    rig_file = tmp_path / "sphere-test.yaml"
    rig_file.write_text(yaml.safe_dump(SPHERE_RIG))
    out = subprocess.run([sys.executable, "-m", "anc_audio", "probe", str(rig_file), "--yes", "--json",
                          str(tmp_path / "p.json")], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "wiring and inputs as the rig says" in out.stdout and "round trip: 8.33 ms" in out.stdout
    s = json.loads((tmp_path / "p.json").read_text())
    assert [w["output"] for w in s["wiring"]] == [1, 2, 3, 4] and s["mismatches"] == []
    assert len(s["inputs"]) == 8 and all(isinstance(w["heard"][0]["delay_s"], float) for w in s["wiring"])


def test_a_run_reads_its_levels_in_db_spl_with_the_rigs_sensitivities(calibrated_sphere):
    """The same calibration (its key leaves the sensitivities out) run on the rig with them: per_mic's levels
    are the amplitudes' dBFS (RMS: a tone's peak less 3 dB) plus 94 dB less each mic's sensitivity."""
    from anc_audio import monitor

    rig, cal, folder = calibrated_sphere
    sens = {5: -20.0, 6: -26.0, 7: -32.0}
    with_spl = dataclasses.replace(rig, device=dataclasses.replace(rig.device, mic_sensitivity=tuple(sens.items())))
    res = monitor.run(with_spl, open_backend(with_spl, cache_dir=folder), cal, duration_s=8.0, before_s=2.0,
                      display=False)
    pm = res.summary["per_mic"]
    assert pm["level_unit"] == "dB SPL"
    want = 20 * np.log10(np.asarray(pm["scattered_before"]) / np.sqrt(2)) + 94 - np.array(list(sens.values()))
    assert np.allclose(pm["scattered_before_level"], want, atol=1e-4)
    res = monitor.run(rig, open_backend(rig, cache_dir=folder), cal, duration_s=8.0, before_s=2.0, display=False)
    assert res.summary["per_mic"]["level_unit"] == "dB FS"


@pytest.mark.parametrize("extra, message", [
    (["--calibrator", "94", "--calibrator-hz", "0"], "probe: argument --calibrator-hz: 0 Hz must be above 0 Hz"),
    (["--calibrator", "94", "--calibrator-hz", "10"], "--calibrator-hz 10: a calibrator's tone is 20 Hz to 21600 Hz "
                                                      "(0.9 x the device's Nyquist frequency); 250 or 1000 Hz as a "
                                                      "rule"),
    (["--calibrator", "94", "--calibrator-hz", "30000"], "--calibrator-hz 30000: a calibrator's tone is 20 Hz to "
                                                         "21600 Hz (0.9 x the device's Nyquist frequency); 250 or "
                                                         "1000 Hz as a rule"),
    (["--calibrator", "nan"], "probe: argument --calibrator: nan dB SPL is not finite"),
    (["--calibrator", "0"], "probe: argument --calibrator: 0 dB SPL must be at least 70 dB SPL"),
    (["--calibrator-hz", "1000"], "--calibrator-hz: give --calibrator DB too (the calibrator's level)"),
])
def test_bad_calibrator_options_are_refused_before_any_take(tmp_path, extra, message):
    import yaml

    from conftest import SPHERE_RIG

    rig_file = tmp_path / "sphere-test.yaml"
    rig_file.write_text(yaml.safe_dump(SPHERE_RIG))
    out = subprocess.run([sys.executable, "-m", "anc_audio", "probe", str(rig_file), "--yes", *extra],
                         capture_output=True, text=True, timeout=120)
    assert (out.returncode, out.stderr) == (1, f"anc-audio: error: {message}\n")


def test_a_probe_without_yes_and_with_stdin_closed_says_so(tmp_path):
    import yaml

    from conftest import SPHERE_RIG

    rig_file = tmp_path / "sphere-test.yaml"
    rig_file.write_text(yaml.safe_dump(SPHERE_RIG))
    out = subprocess.run([sys.executable, "-m", "anc_audio", "probe", str(rig_file)], capture_output=True, text=True,
                         timeout=120, stdin=subprocess.DEVNULL)
    assert out.returncode == 1
    assert out.stderr == ("anc-audio: error: no answer on standard input (it is closed): give --yes to go on without "
                          "asking\n")


def test_the_wiring_is_compared_with_the_calibration_where_there_is_one(calibrated_sphere):
    """On hardware a rig often has no positions: what its calibration measured says which mic heard each
    loudspeaker first. Re-cabled since (loudspeakers 1 and 3 swapped): named against the calibration."""
    from anc_audio.probe import calibration_delays

    rig, cal, folder = calibrated_sphere
    clean = probe(rig, open_backend(rig, cache_dir=folder), prompt=_quiet, calibration=cal)
    assert clean["mismatches"] == [] and clean["expected_from"] == "calibration"  # (calibrate's result: no folder)
    d = calibration_delays(cal)
    measured = np.array([[next((h["delay_s"] for h in w["heard"] if h["input"] == m), np.nan) for m in range(1, 8)]
                         for w in clean["wiring"][:3]])
    assert np.nanmax(np.abs(measured - d - np.nanmedian(measured - d))) < 0.3e-3  # the same delays, one offset
    s = probe(rig, open_backend(_wired(rig, actuators=(3, 2, 1)), cache_dir=folder), prompt=_quiet, calibration=cal)
    assert [m.split(";")[0] for m in s["mismatches"]] == ["output 1 is heard first at input 3",
                                                         "output 3 is heard first at input 1"]
    assert s["mismatches"][0].endswith("in the calibration, actuator 1 was heard first at input 1 (inner) (it "
                                       "sounds like actuator 3: are two cables swapped?)")


def test_probe_compares_with_calibrate_name_by_default(tmp_path, monkeypatch):
    import yaml

    from conftest import SPHERE_RIG

    monkeypatch.chdir(tmp_path)
    rig_file = tmp_path / "sphere-test.yaml"
    d = json.loads(json.dumps(SPHERE_RIG))
    d["calibration"] = {"sweep_s": 1.0, "tail_s": 0.3}
    rig_file.write_text(yaml.safe_dump(d))
    run = [sys.executable, "-m", "anc_audio"]
    assert subprocess.run(run + ["calibrate", str(rig_file), "--yes"], capture_output=True, timeout=300).returncode == 0
    out = subprocess.run(run + ["probe", str(rig_file), "--yes", "--json", "p.json"], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    assert "comparing the wiring with the calibration in calibrate/sphere-test" in out.stdout
    assert json.loads((tmp_path / "p.json").read_text())["expected_from"] == "calibration calibrate/sphere-test"
