"""A dead inner mic dropped during a run: G identified again without it from the stored stages, the
controller's paths swapped between two blocks, control going on."""

import copy
from dataclasses import replace

import numpy as np
import pytest
import yaml

from anc_audio import monitor
from anc_audio import rig as rigs
from anc_audio.backends import events as ev
from anc_audio.backends import open_backend
from anc_audio.calibration import calibrate, paths
from anc_audio.control.controller import Controller
from anc_audio.control.controller import paths as controller_paths
from conftest import SPHERE_RIG


@pytest.fixture
def sphere(calibrated_sphere):
    return calibrated_sphere


def test_without_is_the_identification_of_a_calibration_that_never_had_the_mic(sphere):
    rig, cal, _ = sphere
    firs = paths.without(cal, [1])
    keep = [0, 2, 3, 4, 5, 6]  # mics: inner 1, 3, 4, then the outer ones
    key = copy.deepcopy(cal.rig)
    key["channels"]["inner"] = [1, 3, 4]
    sub = {n: replace(s, frf=s.frf[:, keep], noise=s.noise[:, keep]) for n, s in cal.stages.items()}
    ref = paths.from_stages(key, sub["present"], sub["removed"])
    assert np.array_equal(firs["G"].taps[:, 1], np.zeros_like(firs["G"].taps[:, 1]))
    np.testing.assert_allclose(firs["G"].taps[:, [0, 2, 3]], ref.firs["G"].taps, rtol=1e-9, atol=1e-12)
    assert firs["H_i"] is cal.firs["H_i"] and firs["H_p"] is cal.firs["H_p"]


def test_swapped_paths_are_those_the_kernel_runs_from_the_next_block(sphere):
    rig, cal, _ = sphere
    ctl = Controller(rig, controller_paths(cal), rig.device.blocksize, record_s=2.0, step=1e-6)
    new = controller_paths(cal, paths.without(cal, [1]))
    ctl.swap_paths(new, released=[1])
    fresh = Controller(rig, new, rig.device.blocksize, record_s=2.0, step=1e-6)
    assert np.array_equal(ctl.felms.arrays.GH, fresh.felms.arrays.GH)
    assert np.array_equal(ctl.felms.arrays.Hm, fresh.felms.arrays.Hm)
    assert ctl.watch.freeze[1] == 0 and ctl.watch.freeze[0] == 1
    rng = np.random.default_rng(1)
    out_a = np.zeros((rig.device.blocksize, rig.device.outputs), np.float32)
    out_b = out_a.copy()
    for _ in range(20):  # the same blocks through both: the same estimate
        x = (0.1 * rng.standard_normal((rig.device.blocksize, rig.device.inputs))).astype(np.float32)
        ctl._call(x, out_a, 0)
        fresh._call(x, out_b, 0)
    np.testing.assert_allclose(ctl.signals.e, fresh.signals.e, rtol=1e-12, atol=1e-15)
    with pytest.raises(ValueError, match="do not fit a FELMS"):
        ctl.swap_paths({"G": new["G"][:, :, :2], "H_i": new["H_i"], "H": new["H"]})


def test_a_dead_inner_mic_is_dropped_and_control_goes_on(sphere, make_rig, scene_cache, tmp_path):
    """Inner mic 2 dead at 8 s: named, dropped from G within a second or two, adaptation resumes; the truth
    over the last 5 s within 2 dB of a calibration of the same rig without that mic."""
    rig, cal, tmp = sphere
    (tmp / "events.yaml").write_text(yaml.safe_dump([{"at_s": 8.0, "event": "dead_mic", "channel": 2}]))
    res = monitor.run(rig, open_backend(rig, cache_dir=tmp), cal, duration_s=24.0, before_s=2.0, display=False,
                      events=ev.load(tmp / "events.yaml", rig))
    s = res.summary
    assert [(c["dropped_inner"], c["dropped_outer"]) for c in s["path_changes"]] == [([2], [])]
    assert 8.0 < s["path_changes"][0]["time_s"] < 10.0
    assert s["state"] == "adapting" and res.exit_code == 0
    assert s["reduction_db"]["estimated_reliable"]  # mic 2 was out of the estimate before the last 5 s
    # the same rig built without that mic, calibrated and run healthy
    without = copy.deepcopy(SPHERE_RIG)
    inner = rig.scene.inner
    without["scene"]["inner"] = [list(map(float, inner[i])) for i in (0, 2, 3)]
    without["channels"].update(inner=["1-3"], outer=["4-6"], reference=7)
    without["calibration"] = {"sweep_s": 1.0, "tail_s": 0.3}
    rig3 = rigs.from_dict(without, str(tmp_path / "sphere-3.yaml"))
    backend3 = open_backend(rig3, cache_dir=scene_cache)
    cal3 = calibrate(rig3, backend3, tmp_path / "cal3", figures=False, say=lambda line: None)
    ref = monitor.run(rig3, backend3, cal3, duration_s=24.0, before_s=2.0, display=False)
    assert abs(s["reduction_db"]["truth_mean"] - ref.summary["reduction_db"]["truth_mean"]) <= 2.0
