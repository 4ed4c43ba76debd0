"""The study end to end: the BEM sphere against the exact series, and the study's own logic."""

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from anc_audio import rig, study
from anc_audio.cli import main


def _sphere_rig(solver, actuators=None):
    data = {
        "name": f"sphere-{solver}", "backend": "sim",
        "channels": {"inner": ["1-26"], "outer": ["27-52"], "reference": 53, "actuators": ["1-26"]},
        "control": {"frequency_hz": 280},
        "scene": {
            "body": {"shape": "sphere", "radius": 0.3},
            "inner": {"lattice": {"size": [0.7, 0.7, 0.7], "counts": [3, 3, 3]}},
            "actuators": {"lattice": {"size": [1.2, 1.2, 1.2], "counts": [3, 3, 3]}},
            "outer": {"lattice": {"size": [2.0, 2.0, 2.0], "counts": [3, 3, 3]}},
            "primary": {"plane_wave": {"from_azimuth_deg": 0}, "level_pa": 1.0},
            "solver": solver,
        },
    }
    if actuators is not None:  # (count, arc radius)
        data["channels"]["actuators"] = [f"1-{actuators[0]}"]
        data["scene"]["actuators"] = {"arc": {"radius": actuators[1], "count": actuators[0]}}
    return rig.from_dict(data, f"<sphere-{solver}>")


def test_far_field_grid_and_subsets():
    _, _, dirs = study.far_field_directions(5.0)
    assert dirs.shape == (36 * 72, 3) and np.allclose(np.linalg.norm(dirs, axis=1), 1.0)
    pts = np.random.default_rng(0).normal(size=(54, 3))
    sub = study.spread_subset(pts, 28)
    assert len(set(sub)) == 28 and sub[0] == 0


def test_study_of_a_sphere_series_is_consistent():
    res = study.run_case(study.Case(_sphere_rig("series"), 280.0, lam="gcv", inner_subset=8))
    assert 0 < res["estimation_error"] < 1
    assert res["control_error"] < 1
    # the study's residual at the error mics is the one its figures show
    pm = res["per_mic"]
    red = 10 * np.log10(np.sum(pm["scattered_pa"] ** 2) / np.sum(pm["controlled_pa"] ** 2))
    assert res["reduction_db"]["error_sensors_mean"] == pytest.approx(red)
    assert res["subset"]["ratio_to_full"] > 1.0  # 8 inner mics estimate worse than 26


def test_far_field_minimum_is_sought_between_the_grid_directions(monkeypatch):
    case = study.Case(_sphere_rig("series"), 280.0, lam="gcv")
    monkeypatch.setattr(study, "GRID_STEP_DEG", 1.0)
    dense = study.run_case(case)["reduction_db"]["farfield_min_grid"]
    monkeypatch.setattr(study, "GRID_STEP_DEG", 15.0)
    coarse = study.run_case(case)["reduction_db"]
    assert abs(coarse["farfield_min_grid"] - dense) > 0.3  # the coarse grid alone misses the worst direction
    assert coarse["farfield_min"] <= coarse["farfield_min_grid"]
    assert coarse["farfield_min"] == pytest.approx(dense, abs=0.1)


@pytest.mark.slow
def test_bem_sphere_study_agrees_with_the_exact_series_end_to_end():
    exact = study.run_case(study.Case(_sphere_rig("series"), 280.0, lam=1e-3))
    bem = study.run_case(study.Case(_sphere_rig("bem"), 280.0, lam=1e-3))
    assert bem["elements"] > 0 and exact["elements"] == 0
    assert bem["estimation_error"] == pytest.approx(exact["estimation_error"], rel=0.1, abs=0.005)
    for key in ("error_sensors_mean", "farfield_mean", "plane_z0_mean", "plane_y0_mean"):
        assert bem["reduction_db"][key] == pytest.approx(exact["reduction_db"][key], abs=1.0), key
    assert np.allclose(bem["per_mic"]["scattered_pa"], exact["per_mic"]["scattered_pa"], rtol=0.02)


def test_study_command_writes_json_and_figures(tmp_path, capsys):
    data = yaml.safe_load((Path(__file__).resolve().parent.parent / "rigs" / "paper-config3.yaml").read_text())
    data["scene"]["body"] = {"shape": "sphere", "radius": 0.4}
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "study.json"
    assert main(["study", str(path), "--out", str(tmp_path), "--json", str(out), "--inner-subset", "9"]) == 0
    d = json.loads(out.read_text())
    assert d["frequency_hz"] == 280.0
    for key in ("estimation_error", "control_error"):
        assert 0 <= d[key] < 1
    assert set(d["reduction_db"]) >= {"error_sensors_mean", "error_sensors_min", "farfield_min", "farfield_mean",
                                      "plane_z0_mean", "plane_z0_min"}
    assert (tmp_path / "study-paper-config3-280Hz.png").stat().st_size > 10000
    assert "study: scattered noise" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["study", str(path), "--inner-subset", "18"])


def _with(r, **scene):
    import dataclasses

    return dataclasses.replace(r, scene=dataclasses.replace(r.scene, **scene))


def test_an_arrangement_that_cannot_identify_g_well_is_told_what_to_change():
    from anc_audio.acoustics import scene as scenes
    from anc_audio.geometry import Body

    good = _sphere_rig("series")  # 26 loudspeakers for 26 inner mics, around the body
    res = study.run_case(study.Case(good, 280.0, lam="gcv"))
    assert res["warnings"] == [] and res["condition_T_in"] < study.CONDITION_WARN
    # fewer loudspeakers than inner mics
    few = _sphere_rig("series", actuators=(8, 0.8))
    w = study.arrangement_warnings(few, scenes.spec_from_rig(few), 280.0, 10.0)
    assert w == ["8 loudspeakers for 26 inner mics: each row of G has 26 unknowns and 8 equations, so the estimate "
                 "rests on the regularisation (lambda); add loudspeakers, or use at most 8 inner mics"]
    # the loudspeakers bunched on one side: their fields at the inner mics nearly alike
    bunched = _with(good, actuators=np.array([0.0, 0.0, 2.0]) + 0.02 * np.asarray(good.scene.actuators))
    res = study.run_case(study.Case(bunched, 280.0, lam="gcv"))
    assert res["condition_T_in"] > study.CONDITION_WARN
    assert any(x.startswith("T_in's condition number is ") and x.endswith("spread the loudspeakers around the body, "
                                                                           "or move the inner mics where the "
                                                                           "loudspeakers' fields differ")
               for x in res["warnings"])
    # a box whose mesh is capped, an inner mic 5 mm from its face (no BEM solve: the mesh's size is enough)
    box = _with(good, body=Body("box", (0.6, 0.6, 0.6)), solver="bem",
                inner=np.vstack([[0.305, 0.0, 0.0], np.asarray(good.scene.inner)[1:] * 1.5]))
    spec = scenes.spec_from_rig(box)
    h = scenes.mesh_size(spec, 280.0, np.concatenate([box.scene.inner, box.scene.outer]))
    assert h > 0.005
    # whatever the reason, a poor estimate of the primary's scattered field (random box 1: 72 %, 2.7 dB)
    assert study.arrangement_warnings(good, scenes.spec_from_rig(good), 280.0, 10.0, estimation=0.72) == [
        "G estimates the primary's scattered field with an error of 72 % (over 50 %): control of that estimate can "
        "take little of the real one away; put more inner mics nearer the body (a third of a wavelength apart at "
        "most), or loudspeakers around more of it"]
    assert study.arrangement_warnings(good, scenes.spec_from_rig(good), 280.0, 10.0, estimation=0.3) == []
    w = study.arrangement_warnings(box, spec, 280.0, 10.0)
    assert w[-1] == (f"inner 1 is 5 mm from the surface, nearer than its {1e3 * h:.0f} mm elements resolve (the mesh "
                     f"is capped at its size): the fields there are not accurate; move them out to {1e3 * h:.0f} mm "
                     "or more")


def test_the_study_predicts_the_noise_and_the_estimation_error_calibrate_finds(calibrated_sphere):
    """The study's default lambda is calibrate's rule (the larger of the discrepancy principle's against the
    noise the rig's calibration will measure, and leave-one-out cross-validation's): that noise, drawn from the
    rig alone, is the calibration's measured floor; lambda and the estimation error follow."""
    from anc_audio.calibration import noise, paths

    r, cal, _ = calibrated_sphere
    n_i, A = len(r.channels.inner), len(r.channels.actuators)
    _, measured = paths._s_out(cal.stages["present"], cal.stages["removed"], n_i, A)
    i = cal.f0_index
    predicted = noise.noise_norm(r, 280.0) * noise.full_scale_per_unit(r, cal.frequencies[i])
    assert abs(20 * np.log10(predicted / measured[i])) < 1.5
    res = study.run_case(study.Case(r, 280.0))
    assert res["lambda_rule"] == "cross-validation"  # on this rig the larger (the discrepancy's: 0.0566 of s_max)
    assert abs(np.log(res["lambda_relative"] / cal.lam_relative[i])) < np.log(1.3)
    assert cal.estimation_error / 1.5 <= res["estimation_error"] <= 1.5 * cal.estimation_error


@pytest.mark.parametrize("seed", [2, 3])
def test_the_study_predicts_calibrate_and_run_on_random_arrangements(seed, tmp_path):
    """Random spheres (anc_audio.arrangements): the study's reduction at the error mics within 3 dB of the
    truth that calibrate + run --fast deliver, its estimation error within a factor 1.5 of calibrate's.
    Measured: seed 2 (11 inner, 13 loudspeakers, 16 outer, 220 Hz): 11.6 against 12.0 dB, 28.6 % against
    25.9 %; seed 3 (13 / 11 / 10, 220 Hz): 9.2 against 9.3 dB, 34.4 % against 36.5 %."""
    from anc_audio import monitor
    from anc_audio.arrangements import random_rig
    from anc_audio.backends import open_backend
    from anc_audio.calibration import calibrate

    d = random_rig(seed, shape="sphere")
    path = tmp_path / "random.yaml"
    path.write_text(yaml.safe_dump(d))
    r = rig.load(path)
    s = study.run_case(study.Case(r, r.control.frequency_hz))
    cal = calibrate(r, open_backend(r), tmp_path / "cal", figures=False, say=lambda line: None)
    res = monitor.run(r, open_backend(r), cal, duration_s=30.0, before_s=4.0, display=False)
    truth = res.summary["reduction_db"]["truth_mean"]
    assert abs(s["reduction_db"]["error_sensors_mean"] - truth) <= 3.0, (s["reduction_db"], truth)
    assert cal.estimation_error / 1.5 <= s["estimation_error"] <= 1.5 * cal.estimation_error


def test_random_arrangements_are_rigs_with_everything_where_it_is_drawn():
    from anc_audio.arrangements import INNER_M, LOUDSPEAKERS_M, OUTER_M, random_rig

    for seed, shape in ((1, "sphere"), (4, "box"), (7, None)):
        r = rig.from_dict(random_rig(seed, shape=shape), "<random>")
        body = r.scene.body
        for pts, (lo, hi) in ((r.scene.inner, INNER_M), (r.scene.actuators, LOUDSPEAKERS_M),
                              (r.scene.outer, OUTER_M)):
            d = body.distance(pts)
            assert np.all((d >= lo - 1e-3) & (d <= hi + 1e-3)), d
        assert 8 <= len(r.scene.inner) <= 40 and 6 <= len(r.scene.actuators) <= 30 and 6 <= len(r.scene.outer) <= 30
        assert 150 <= r.control.frequency_hz <= 400
    assert rig.from_dict(random_rig(4, shape="box"), "<b>").scene.body.shape == "box"
    assert random_rig(3) == random_rig(3)  # the seed is the arrangement
