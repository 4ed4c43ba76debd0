"""Identification in place (issue 31, part 2): `calibration.separation: in_situ` subtracts each source's direct
field as a model predicts it; the body (a wall) is never removed. Checked against the simulator's removal truth:
an exact model separates as the removal does, a model's errors leave exactly their own mark, the band where the
separation holds refuses a tone outside it, and what a calibration says of it is kept."""

import numpy as np
import pytest

from anc_audio.acoustics import source_model
from anc_audio.backends import open_backend
from anc_audio.calibration import calibrate, identify_folder, store
from anc_audio.calibration.measure import Measurement
from anc_audio.errors import CalibrationError, RigError

WALL = {"shape": "wall", "point": [-0.5, 0, 0], "normal": [1, 0, 0]}
EXACT = {"scene__source_model_error": {"gain_db": 0, "phase_deg": 0, "position_m": 0}, "scene__position_error_m": 0}
FAST = {"sweep_s": 1.0, "tail_s": 0.3}


def _rig(make_rig, calibration=None, **changes):
    return make_rig(**{"scene__body": WALL, "control__frequency_hz": 150,
                       "calibration": {**FAST, "separation": "in_situ", **(calibration or {})}, **changes})


def test_the_source_model_is_the_removed_field_with_the_seeded_errors(make_rig, scene_cache):
    """The simulator's model over its own removed field is the drawn errors' factor (gain, phase, and the
    propagation from where the model puts each source and mic), every error within its bound; its gains and noise
    are those of a rig without the errors (their random streams are apart)."""
    r = _rig(make_rig, scene__source_model_error={"gain_db": 0.3, "phase_deg": 2.0, "position_m": 0.02},
             scene__position_error_m=0.01)
    sim = open_backend(r, cache_dir=scene_cache).simulator
    f = np.array([60.0, 150.0, 400.0])
    errors = source_model.draw(r.scene, 4, 7)
    assert np.all(np.abs(20 * np.log10(errors.gain)) <= 0.3) and np.all(np.abs(np.rad2deg(errors.phase)) <= 2.0)
    assert np.all(np.linalg.norm(errors.source_offset, axis=1) <= 0.02)
    assert np.all(np.linalg.norm(errors.mic_offset, axis=1) <= 0.01) and np.ptp(errors.gain) > 0
    ratio = sim.source_model(f) / sim.transfer(f, present=False)
    for i, fi in enumerate(f):
        want = source_model.factors(sim._spec, errors, 2 * np.pi * fi / sim._spec.speed_of_sound, 7)
        np.testing.assert_allclose(ratio[i], want, rtol=1e-9)
    plain = open_backend(make_rig(scene__body=WALL), cache_dir=scene_cache).simulator
    assert np.array_equal(plain.loudspeaker_gain, sim.loudspeaker_gain) and np.array_equal(plain.mic_gain, sim.mic_gain)


def test_an_exact_model_separates_as_the_removal_does(make_rig, scene_cache, tmp_path):
    """No model error: the modelled direct field is the measured removed stage (to the measurement's noise and
    window), and the in-situ G estimates the primary's scattered field as the removal's does."""
    r = _rig(make_rig, calibration={"source_model": {"gain_db": 0, "phase_deg": 0, "path_m": 0}}, **EXACT)
    backend = open_backend(r, cache_dir=scene_cache)
    cal = calibrate(r, backend, tmp_path / "cal", lam=1e-3, figures=False, say=lambda line: None)
    s = cal.summary()
    assert s["separation"]["method"] == "in_situ" and s["separation"]["band_hz"] == [40.0, 600.0]
    assert abs(s["estimation_error_in_situ"] - s["estimation_error_removal"]) < 0.01 * s["estimation_error_removal"]
    m = Measurement(r, backend, input)
    truth = m.stage("removed")
    m.restore()
    model = cal.stages["removed"].frf
    band = (truth.frequencies >= 60) & (truth.frequencies <= 550)
    off = np.abs(model[band] - truth.frf[band]) / np.abs(truth.frf[band])
    assert np.median(off) < 2e-3 and off.max() < 0.02
    assert np.all(cal.stages["removed"].noise == 0)  # a model has no measurement noise


def test_a_models_errors_leave_their_own_mark_on_the_scattered_field(make_rig, scene_cache, tmp_path):
    """The in-situ scattered field minus the removal's truth is the model's error on the direct field,
    D (factors - 1), to the measurement's noise: the separation adds nothing else."""
    r = _rig(make_rig, calibration={"source_model": {"gain_db": 0, "phase_deg": 0, "path_m": 0}},  # (unwarned)
             scene__source_model_error={"gain_db": 0.3, "phase_deg": 3.0, "position_m": 0.02},
             scene__position_error_m=0.01)
    backend = open_backend(r, cache_dir=scene_cache)
    cal = calibrate(r, backend, tmp_path / "cal", figures=False, say=lambda line: None)
    m = Measurement(r, backend, input)
    truth = m.stage("removed")
    m.restore()
    present = cal.stages["present"]
    i = int(np.argmin(np.abs(present.frequencies - 150.0)))
    s_in, s_true = present.frf[i] - cal.stages["removed"].frf[i], present.frf[i] - truth.frf[i]
    predicted = truth.frf[i] - cal.stages["removed"].frf[i]  # D - D_model, as measured
    sim = backend.simulator
    factors = source_model.factors(sim._spec, source_model.draw(r.scene, 4, 7),
                                   2 * np.pi * 150.0 / sim._spec.speed_of_sound, 7)
    exact = sim.transfer([150.0], present=False)[0] * (1 - factors)
    assert np.linalg.norm(s_in - s_true - predicted) < 1e-12 * np.linalg.norm(s_true)
    block = np.exp(-2j * np.pi * 150.0 * r.device.blocksize / r.device.samplerate_hz)  # (the stream's block)
    assert np.linalg.norm(predicted - exact * block) < 0.05 * np.linalg.norm(exact)
    assert np.linalg.norm(exact) > 0.01 * np.linalg.norm(s_true)  # the errors are there to see


def test_a_tone_outside_the_band_where_the_separation_holds_is_refused(make_rig, scene_cache, tmp_path):
    """At 280 Hz the model's uncertainty (0.1 dB, 1 deg, 15 mm) is over a fifth of the sphere-test wall's field at
    its outer mics: refused in one line with the band and what would widen it; the measured stage is kept."""
    r = _rig(make_rig, control__frequency_hz=280)
    with pytest.raises(CalibrationError) as exc:
        calibrate(r, open_backend(r, cache_dir=scene_cache), tmp_path / "cal", figures=False, say=lambda line: None)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(
        f"{r.path}: calibration.separation: in_situ does not hold at 280 Hz: the source model's uncertainty (0.1 dB, "
        "1 deg, 15 mm of path: calibration.source_model) is ")
    assert "of the scattered field it separates at the outer mics, over 20 %; it holds over 40-" in msg
    assert "a more accurate source model, mics whose positions are known better" in msg
    kept = msg.split("the measured stage is kept in ")[1].split(" (")[0]
    assert store.read_meta(kept)["stages"] == ["present"]


def test_what_an_in_situ_calibration_says_is_kept(make_rig, scene_cache, tmp_path):
    """Its JSON's separation and truth, read back and kept by identify; its removed stage is the model's; a removed
    stage asked for, A-B-A, or a backend without a source model refused in one line."""
    r = _rig(make_rig)
    out = tmp_path / "cal"
    cal = calibrate(r, open_backend(r, cache_dir=scene_cache), out, figures=False, say=lambda line: None)
    s = cal.summary()
    assert s["separation"] == {"method": "in_situ", "band_hz": s["separation"]["band_hz"],
                               "source_model": {"gain_db": 0.1, "phase_deg": 1.0, "path_m": 0.015}}
    lo, hi = s["separation"]["band_hz"]
    assert lo <= 150 <= hi and 0 < s["estimation_error_in_situ"] < 1.5 * s["estimation_error_removal"]
    assert any(n.startswith("in situ: the body was not removed") for n in s["notes"])
    back = store.load(out, r)
    assert back.summary()["separation"] == s["separation"]
    assert back.summary()["estimation_error_in_situ"] == s["estimation_error_in_situ"]
    again = identify_folder(out, figures=False, say=lambda line: None)
    assert again.summary()["separation"] == s["separation"]
    assert np.array_equal(back.stages["removed"].frf, cal.stages["removed"].frf)
    with pytest.raises(CalibrationError) as exc:
        calibrate(r, open_backend(r, cache_dir=scene_cache), out, stage="removed", figures=False)
    assert str(exc.value) == ("--stage 'removed': expected one of present (calibration.separation: in_situ measures "
                              "no removed stage)")
    with pytest.raises(RigError) as exc:
        _rig(make_rig, calibration={"stages": ["present", "removed", "present"]})
    assert str(exc.value).endswith("calibration.stages: A-B-A measures the body removed between two present stages, "
                                   "and calibration.separation: in_situ removes nothing: leave stages out")

    class Hardware:
        simulator = None

    with pytest.raises(CalibrationError) as exc:
        calibrate(r, Hardware(), tmp_path / "hw", figures=False)
    assert "calibration.separation: in_situ needs a model of every loudspeaker's direct field" in str(exc.value)
    # a removal's calibration says so too
    plain = make_rig(calibration=FAST)
    s = calibrate(plain, open_backend(plain, cache_dir=scene_cache), tmp_path / "rem", figures=False,
                  say=lambda line: None).summary()
    assert s["separation"] == {"method": "removal", "band_hz": [40.0, 600.0]} and "estimation_error_in_situ" not in s


def test_in_situ_asked_of_a_removable_body_is_the_same_method(make_rig, scene_cache, tmp_path):
    """A sphere can be removed, and in situ does not: it says it used the model, and estimates near the removal
    (its scattered field is weak against the direct one: a model as good as 0.02 dB, 0.2 deg and 2 mm)."""
    r = make_rig(control__frequency_hz=150, calibration={**FAST, "separation": "in_situ", "source_model": {
        "gain_db": 0.02, "phase_deg": 0.2, "path_m": 0.002}}, scene__source_model_error={
        "gain_db": 0.02, "phase_deg": 0.2, "position_m": 0.001}, scene__position_error_m=0.001)
    s = calibrate(r, open_backend(r, cache_dir=scene_cache), tmp_path / "cal", figures=False,
                  say=lambda line: None).summary()
    assert s["separation"]["method"] == "in_situ"
    assert any(n.startswith("in situ: the body was not removed") for n in s["notes"])
    assert s["estimation_error_in_situ"] < 1.5 * s["estimation_error_removal"] + 0.02


def test_the_study_identifies_in_situ_as_calibrate_does(make_rig):
    """The study's G from the same model of the direct field (the same seeded errors): an exact model gives the
    removal's figures to rounding, a model's errors their own; the model's uncertainty against the wall's field."""
    from anc_audio import study

    exact = study.run_case(study.Case(_rig(make_rig, **EXACT), 150.0))["separation"]
    assert exact["method"] == "in_situ"
    assert abs(exact["estimation_error_in_situ"] - exact["estimation_error_removal"]) < 1e-9
    off = study.run_case(study.Case(_rig(make_rig, scene__source_model_error={
        "gain_db": 0.5, "phase_deg": 5.0, "position_m": 0.03}), 150.0))["separation"]
    assert abs(off["estimation_error_in_situ"] - off["estimation_error_removal"]) > 1e-4
    assert 0.05 < off["uncertainty_ratio"] < 0.2  # 0.1 dB, 1 deg, 15 mm at 150 Hz against its field
    assert study.run_case(study.Case(make_rig(scene__body=WALL), 150.0))["separation"] == {"method": "removal"}


def test_a_broadband_band_beyond_the_separations_is_refused(make_rig, scene_cache, tmp_path):
    r = _rig(make_rig, control__reference="broadband", control__band_hz=[60, 400], control__taps=16)
    with pytest.raises(CalibrationError) as exc:
        calibrate(r, open_backend(r, cache_dir=scene_cache), tmp_path / "cal", figures=False, say=lambda line: None)
    msg = str(exc.value)
    assert msg.startswith(f"{r.path}: control.band_hz: [60, 400] Hz reaches beyond the band where "
                          "calibration.separation: in_situ holds for this rig (40-") and "\n" not in msg
    assert "narrow the control band, or widen the separation's" in msg and "the measured stage is kept in" in msg


def test_the_bundled_active_wall_identifies_in_place_within_the_issues_figures():
    """active-wall, as the study sees it at each of its tones: the separation holds (the model's uncertainty
    under a fifth of the wall's field), the in-situ G within 1.5 x the removal's error, control 10 dB at least
    (the runs' truths are docs/validation.md's, within 0.8 dB of these)."""
    from anc_audio import study
    from anc_audio.cli import load_rig

    r = load_rig("active-wall")
    assert r.calibration.separation == "in_situ" and r.scene.body.shape == "wall"
    for f in r.control.frequencies:
        res = study.run_case(study.Case(r, float(f)))
        sep = res["separation"]
        assert sep["uncertainty_ratio"] < 0.2, f
        assert sep["estimation_error_in_situ"] <= 1.5 * sep["estimation_error_removal"], f
        assert res["reduction_db"]["error_sensors_mean"] >= 10.0, f
