"""A calibration that measures its own drift (calibration.stages: [present, removed, present]): the fit of the
air, each mic's gain and a moved mic against exact cases, the scattered field formed against a drifting lab
checked against the simulator's truth, stored and read back, and bad stage lists in one line."""

import copy
from dataclasses import replace

import numpy as np
import pytest
import yaml

from anc_audio import rig as rigs
from anc_audio.backends import open_backend
from anc_audio.calibration import calibrate, identify_folder, matching, paths, store
from anc_audio.calibration.drift import REPEAT, combine
from anc_audio.errors import CalibrationError, RigError
from anc_audio.rig import speed_of_sound
from conftest import SPHERE_RIG


def _rig(tmp, stages, drift=None, name="sphere-aba"):
    d = copy.deepcopy(SPHERE_RIG)
    d["name"] = name
    d["calibration"] = {"sweep_s": 1.0, "tail_s": 0.3, "stages": list(stages)}
    if drift is not None:
        d["scene"]["between_stages"] = drift
    return rigs.from_dict(d, str(tmp / f"{name}.yaml"))


@pytest.fixture(scope="module")
def still(tmp_path_factory):
    """The sphere rig calibrated A-B-A in a still lab."""
    tmp = tmp_path_factory.mktemp("still")
    rig = _rig(tmp, ["present", "removed", "present"])
    cal = calibrate(rig, open_backend(rig, cache_dir=tmp), tmp / "cal", figures=False, say=lambda line: None)
    return rig, cal, tmp


def test_a_still_lab_repeats_itself(still):
    rig, cal, tmp = still
    d = cal.drift
    assert d.repeat_error < 5e-3 and abs(d.temperature_fitted_c) < 0.02 and d.moved_mics == []
    assert np.max(np.abs(d.per_mic_db)) < 0.05 and np.max(np.abs(d.per_mic_deg)) < 0.5
    assert d.warning is None and list(cal.measured_stages) == ["present", "removed", REPEAT]
    assert cal.estimation_error < 0.5 and cal.summary()["drift"]["moved_mics"] == []


def test_an_aba_calibration_is_stored_read_and_identified_again(still):
    rig, cal, tmp = still
    meta = store.read_meta(tmp / "cal")
    assert set(meta["stages"]) == {"present", "removed", REPEAT} and meta["drift"]["repeat_error"] == pytest.approx(
        cal.drift.repeat_error)
    back = store.load(tmp / "cal", rig)
    assert back.drift.summary() == cal.drift.summary()
    np.testing.assert_allclose(back.stages["present"].frf, cal.stages["present"].frf, rtol=1e-12)
    again = identify_folder(tmp / "cal", figures=False, say=lambda line: None)
    assert again.estimation_error == pytest.approx(cal.estimation_error, rel=1e-9)
    assert again.drift.summary() == cal.drift.summary()
    warm = paths.at_temperature(back, 25.0)  # run --temperature warps all three
    assert warm.drift is not None and abs(warm.drift.temperature_fitted_c) < 0.02


def test_an_aba_calibration_goes_out_and_in_with_its_three_stages(still, tmp_path):
    """export writes the repeat as a third measurement (SOFA's M, a WAV folder of its own), and identify --from
    reads it back: the same drift, and the same paths to the files' precision."""
    from anc_audio.calibration import identify_from
    from anc_audio.calibration.exchange import export

    rig, cal, tmp = still
    tf, _ = export(tmp / "cal", sofa=tmp_path / "aba.sofa")
    (wav,) = export(tmp / "cal", wav=tmp_path / "wav")
    assert (wav / REPEAT / "primary.wav").is_file()
    assert list(yaml.safe_load((wav / "map.yaml").read_text())["stages"]) == ["present", "removed", REPEAT]
    for source, rtol in ((tf, 1e-9), (wav, 1e-4)):
        back = identify_from(source, rig, tmp_path / f"from-{source.name}", figures=False, say=lambda line: None)
        assert list(back.measured_stages) == ["present", "removed", REPEAT]
        assert back.drift.repeat_error == pytest.approx(cal.drift.repeat_error, rel=rtol, abs=1e-6)
        assert back.drift.moved_mics == cal.drift.moved_mics
    two = _rig(tmp_path, ["present", "removed"], name="sphere-aba")  # the same rig measuring two stages
    with pytest.raises(CalibrationError) as exc:
        identify_from(tf, two, tmp_path / "from-two", figures=False, say=lambda line: None)
    assert str(exc.value) == (f"{tf}: GLOBAL_ANCAudioMeasurements 'present, removed, present_again': expected the 2 "
                              "stages present, removed in some order")


def test_the_fit_finds_the_air_each_gain_and_the_moved_mic(still):
    """The repeat made from the first take: warped to 1.2 degC warmer air, one mic's gain up 0.5 dB, another
    mic's paths turned by a different phase for every source (a move, which no gain is)."""
    rig, cal, _ = still
    key = cal.rig
    first, removed = cal.measured_stages["present"], cal.measured_stages["removed"]
    ratio = speed_of_sound(20.0) / speed_of_sound(21.2)  # the repeat's air is 1.2 degC warmer than the first's
    again = paths.warp(first, ratio, 280.0)
    frf = again.frf.copy()
    frf[:, 1] *= 10 ** (0.5 / 20)
    rng = np.random.default_rng(1)
    frf[:, 5] *= np.exp(1j * rng.uniform(-0.3, 0.3, frf.shape[2]))[None, :]
    _, _, d = combine(key, first, removed, replace(again, frf=frf), temperature_c=21.2)
    assert d.temperature_fitted_c == pytest.approx(1.2, abs=0.01)
    assert d.per_mic_db[1] == pytest.approx(0.5, abs=0.02) and abs(d.per_mic_db[0]) < 0.02
    channels = key["channels"]["inner"] + key["channels"]["outer"]
    assert d.moved_mics == [channels[5]]


def test_the_scattered_field_is_formed_against_a_linear_drift(tmp_path):
    """The air warms 2 degC per move of the body: the A-B-A calibration's scattered field (the actuators' at the
    outer mics, the tone) is near the simulator's own at the calibration's end, the two-stage one is not."""
    drift = {"minutes": 10.0, "temperature_c": 2.0}
    errors = {}
    for stages in (["present", "removed"], ["present", "removed", "present"]):
        rig = _rig(tmp_path, stages, drift, name=f"sphere-{len(stages)}")
        backend = open_backend(rig, cache_dir=tmp_path)
        cal = calibrate(rig, backend, tmp_path / f"cal-{len(stages)}", figures=False, say=lambda line: None)
        sim = backend.simulator  # held at the end of the last take, the body back
        i, n_i = cal.f0_index, len(rig.channels.inner)
        f = cal.frequencies[i:i + 1]
        t_present = sim.transfer(f, present=True)[0]
        truth = (t_present - sim.transfer(f, present=False)[0])[n_i:, :3]
        # the take's own timing (a complex factor common to every path, as a still lab measures it) taken out
        m_present = cal.stages["present"].frf[i]
        a = np.vdot(t_present, m_present) / np.vdot(t_present, t_present)
        formed = (m_present - cal.stages["removed"].frf[i])[n_i:, :3] / a
        errors[len(stages)] = np.linalg.norm(formed - truth) / np.linalg.norm(truth)
        if len(stages) == 3:
            assert cal.drift.temperature_fitted_c == pytest.approx(4.0, abs=0.15)  # two moves, and the takes
            running = open_backend(rig, cache_dir=tmp_path).simulator
            running.after_calibration(cal)  # a run's simulator: in the air of the last take, not the middle one
            assert running.temperature_c == pytest.approx(sim.temperature_c, abs=0.01)
            assert running.temperature_c > 24.0
    assert errors[3] < 0.03 and errors[2] > 3 * errors[3], errors


def test_a_large_drift_is_warned_in_one_line(tmp_path):
    rig = _rig(tmp_path, ["present", "removed", "present"], {"minutes": 10.0, "temperature_c": 3.0, "gain_db": 1.0})
    said = []
    cal = calibrate(rig, open_backend(rig, cache_dir=tmp_path), tmp_path / "cal", figures=False, say=said.append)
    warned = [line for line in said if line.startswith("warning: the lab drifted between the stages")]
    assert len(warned) == 1 and "\n" not in warned[0] and cal.drift.warning in warned[0]
    assert cal.drift.repeat_error >= 0.25 * cal.drift.scattered_fraction


def test_a_two_stage_rig_keeps_its_key():
    two = rigs.from_dict(copy.deepcopy(SPHERE_RIG), "x.yaml")
    assert "stages" not in matching.rig_key(two)["calibration"]  # a calibration written before the key matches


@pytest.mark.parametrize("stages, line", [
    (["removed", "present"], "calibration.stages: [removed, present] does not start with present: a calibration "
                             "starts with the body in place ([present, removed], or [present, removed, present] to "
                             "measure its drift)"),
    (["present", "removed", "removed"], "calibration.stages: [present, removed, removed] names removed twice: give "
                                        "[present, removed], or [present, removed, present] (the first stage "
                                        "measured again at the end: its drift)"),
    (["present", "present", "removed"], "calibration.stages: [present, present, removed] names present twice: give "
                                        "[present, removed], or [present, removed, present] (the first stage "
                                        "measured again at the end: its drift)"),
    (["present"], "calibration.stages: [present] has no removed stage: give [present, removed], or [present, "
                  "removed, present] (the first stage measured again at the end: its drift)"),
    (["present", "gone"], "calibration.stages[1]: 'gone' is not one of: present, removed"),
    ("present", "calibration.stages: expected a list of present, removed, got str 'present'"),
])
def test_bad_stages_are_one_line(tmp_path, stages, line):
    d = copy.deepcopy(SPHERE_RIG)
    d["calibration"] = {"stages": stages}
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(d))
    with pytest.raises(RigError) as exc:
        rigs.load(path)
    assert str(exc.value) == f"{path}: {line}"


def test_an_aba_calibration_stage_by_stage(tmp_path):
    rig = _rig(tmp_path, ["present", "removed", "present"])
    backend = open_backend(rig, cache_dir=tmp_path)
    out = tmp_path / "cal"
    for stage in ("present", "removed"):
        assert calibrate(rig, backend, out, stage=stage, figures=False, say=lambda line: None) is None
    cal = calibrate(rig, backend, out, stage=REPEAT, figures=False, say=lambda line: None)
    assert cal.drift is not None and list(cal.measured_stages) == ["present", "removed", REPEAT]
    two = _rig(tmp_path, ["present", "removed"], name="sphere-two")
    with pytest.raises(CalibrationError) as exc:
        calibrate(two, open_backend(two, cache_dir=tmp_path), tmp_path / "two", stage=REPEAT, figures=False)
    assert str(exc.value) == "--stage 'present_again': expected one of present, removed"
