"""An acoustic reference (issue 19.1): a mic that hears the primary and the loudspeakers, their feedback into it
measured by the calibration and removed by the kernel before it is the reference."""

import numpy as np
import pytest

from anc_audio.backends import open_backend
from anc_audio.backends.simulator import loudspeaker_response
from anc_audio.calibration import calibrate, store
from anc_audio.calibration.fit import chain_response
from anc_audio.control import kernels, reference_kernels
from anc_audio.errors import RigError

FAST = {"calibration": {"sweep_s": 1.0, "tail_s": 0.3}}
REF_MIC = [1.0, 0.3, 0.0]  # 0.36 m from the nearest loudspeaker, 3 m from the primary: a strong feedback


def acoustic_rig(make_rig, at=REF_MIC, **changes):
    return make_rig(scene__reference_mic=at, control__reference="acoustic", **FAST, **changes)


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory, scene_cache):
    """The sphere test rig with an acoustic reference, calibrated once, and the same rig's electric run."""
    import copy

    from anc_audio import rig as rigs
    from conftest import SPHERE_RIG

    tmp = tmp_path_factory.mktemp("acoustic")
    out = {}
    for name, control in (("acoustic", {"reference": "acoustic"}), ("electric", {})):
        d = copy.deepcopy(SPHERE_RIG)
        d["calibration"] = dict(FAST["calibration"])
        d["scene"]["reference_mic"] = REF_MIC
        d["control"].update(control)
        rig = rigs.from_dict(d, str(tmp / f"{name}.yaml"))
        cal = calibrate(rig, open_backend(rig, cache_dir=scene_cache), tmp / name, figures=False, say=lambda s: None)
        cal.folder = tmp / name
        out[name] = rig, cal
    return out


def test_the_rig_keys_of_an_acoustic_reference_are_checked(make_rig):
    with pytest.raises(RigError, match=r"scene.reference_mic: a simulated acoustic reference needs the place of its "
                                       r"mic: give scene.reference_mic \[x, y, z\]"):
        make_rig(control__reference="acoustic")
    with pytest.raises(RigError, match="control.reference: an acoustic reference needs the input of its mic: give "
                                       "channels.reference"):
        make_rig(control__reference="acoustic", channels__reference=None, scene=None, backend="soundcard",
                 device__inputs=8, device__outputs=4)
    with pytest.raises(RigError, match=r"scene.reference_mic: position \(0, 0, 0\) m lies inside the body"):
        acoustic_rig(make_rig, at=[0, 0, 0])
    with pytest.raises(RigError, match="control.reference: channels.reference is the reference mic of "
                                       "scene.reference_mic, and there is no primary output"):
        make_rig(scene__reference_mic=REF_MIC, channels__primary=None)
    rig = acoustic_rig(make_rig)
    assert (rig.control.source, rig.control.reference, rig.scene.reference_mic) == ("acoustic", "tonal",
                                                                                    tuple(REF_MIC))


def test_the_kernel_removes_the_feedback_as_a_numpy_convolution_does():
    """x(n) = r(n) - sum_a sum_j h[a, j] u_a(n - d_a - j), the drives of earlier blocks from the ring, for blocks
    of any length up to the smallest delay."""
    rng = np.random.default_rng(3)
    A, K, N = 3, 5, 400
    delay = np.array([7, 9, 12])
    h = rng.standard_normal((A, K))
    u = rng.standard_normal((N, A))
    r = rng.standard_normal(N)
    L = delay.max() + K
    fb = reference_kernels.Feedback(delay, h, np.zeros((A, 2 * L)), np.zeros(1, np.int64))
    noise = reference_kernels.Noise(np.zeros(1), np.zeros(2), np.zeros(2, np.uint64), np.zeros(1))
    ref = reference_kernels.Reference(noise, fb, reference_kernels.Tracker(np.zeros(4), np.zeros((0, 6)), np.zeros(5)))
    io = kernels.Ports(np.zeros(2, np.int64), np.zeros(A, np.int64), -1, 1, 1, 0)
    settings = kernels.Settings(*([1.0] * len(kernels.Settings._fields)))
    state = np.zeros(kernels.STATE_SLOTS)
    got = np.zeros(N)
    n = 0
    for k in rng.integers(1, 8, size=200):  # blocks of 1 to 7 samples (7: the smallest delay)
        k = int(min(k, N - n))
        if k == 0:
            break
        dec_out = np.zeros((k, 2))
        dec_out[:, 1] = r[n:n + k]
        x = np.zeros((k, 1))
        reference_kernels.reference(x, k, dec_out, io, ref, state, settings)
        reference_kernels.feedback_push(fb, np.hstack([u[n:n + k], np.zeros((k, 1))]), k)
        got[n:n + k] = x[:, 0]
        n += k
    want = r.copy()
    for a in range(A):
        full = np.convolve(u[:, a], np.r_[np.zeros(delay[a]), h[a]])[:N]
        want -= full
    assert n == N
    np.testing.assert_allclose(got, want, atol=1e-12)


def test_the_reference_mic_hears_the_scene_and_the_calibration_keeps_its_paths(calibrated, scene_cache):
    """The simulator's reference input is one more receiver of the scene; the calibration measures every
    loudspeaker's path to it (body present and removed), stores them beside the mics' and fits the feedback
    FIRs F through the controller's chain, each after at least one block's control samples."""
    from anc_audio.backends.simulator import Simulator

    rig, cal = calibrated["acoustic"]
    st = cal.stages["present"]
    assert st.reference_frf.shape == (len(cal.frequencies), 4) and st.frf.shape[1] == 7
    assert cal.stages["removed"].reference_frf is not None
    # against the scene: the reference receiver's transfer, with the loudspeakers' chain and the mic's gain
    sim = Simulator(rig, cache_dir=scene_cache, noise=False)
    tr = sim.scene_transfer
    j = int(np.searchsorted(tr.frequencies, 280.0))
    i = cal.f0_index
    sc = rig.scene
    qdot = sc.loudspeaker_pa_at_1m * 4 * np.pi / sc.density
    model = (tr.present[j, -1, :3] * qdot * sim.loudspeaker_gain[:3] * sim._receiver_scale[-1]
             * loudspeaker_response([280.0], sc.loudspeaker_band_hz)[0]
             * np.exp(-2j * np.pi * 280.0 * (sim.latency_samples + rig.device.blocksize) / 48000))
    assert np.abs(st.reference_frf[i, :3] - model).max() < 0.02 * np.abs(model).max()
    # the feedback FIRs: the measured FRFs through the chain at f0, each after at least a block (7 samples)
    F = cal.firs["F"]
    assert F.delay.shape == (1, 3) and F.delay.min() >= 7
    target = chain_response(cal.frequencies[i:i + 1], 48000, 1200)[0] * st.reference_frf[i, :3]
    assert np.abs(F.response(cal.frequencies[i:i + 1])[0, 0] - target).max() < 0.01 * np.abs(target).max()
    # stored and read back
    again = store.load(cal.folder, rig)
    np.testing.assert_array_equal(again.stages["present"].reference_frf, st.reference_frf)
    np.testing.assert_array_equal(again.firs["F"].taps, F.taps)
    # an electric calibration of the same scene has neither, and the acoustic rig refuses it
    _, electric = calibrated["electric"]
    assert electric.stages["present"].reference_frf is None and "F" not in electric.firs
    from anc_audio.errors import CalibrationError

    with pytest.raises(CalibrationError, match="calibrated with control.source = None, but rig sphere-test has "
                                               "acoustic"):
        store.load(electric.folder, rig)


def test_an_acoustic_reference_controls_as_the_electric_one_and_without_neutralisation_misleads(calibrated,
                                                                                               scene_cache):
    """The truth within 2 dB of the electric reference's run, the evaluation and the health right. With the
    loudspeakers' feedback left in the reference (F zeroed) a steady tone is still cancelled (the FELMS adapts
    to whatever tone the reference is), but the reference is no longer the primary's: the evaluation, which
    reads the primary's field through it, is far off the truth and the health warns of a rig that changed."""
    from anc_audio import monitor

    runs = {}
    for name in ("electric", "acoustic"):
        rig, cal = calibrated[name]
        runs[name] = monitor.run(rig, open_backend(rig, cache_dir=scene_cache), cal, duration_s=30.0, before_s=4.0,
                                 display=False).summary
    e, a = runs["electric"], runs["acoustic"]
    assert a["state"] == "adapting" and a["reduction_db"]["truth_mean"] > 10.0
    assert abs(a["reduction_db"]["truth_mean"] - e["reduction_db"]["truth_mean"]) < 2.0
    assert abs(a["reduction_db"]["measured_mean"] - a["reduction_db"]["truth_mean"]) < 1.0
    assert a["health"]["warnings"] == [] and a["health"]["inner_mismatch_max_db"] < -30
    # neutralisation off: the same calibration with F's taps zeroed
    import copy

    rig, cal = calibrated["acoustic"]
    off = copy.copy(cal)
    off.firs = dict(cal.firs)
    off.firs["F"] = copy.deepcopy(cal.firs["F"])
    off.firs["F"].taps[:] = 0.0
    res = monitor.run(rig, open_backend(rig, cache_dir=scene_cache), off, duration_s=30.0, before_s=4.0,
                      display=False)
    s = res.summary
    assert s["state"] == "adapting"
    assert abs(s["reduction_db"]["truth_mean"] - a["reduction_db"]["truth_mean"]) < 1.0
    assert s["reduction_db"]["measured_mean"] < a["reduction_db"]["measured_mean"] - 10.0
    assert s["health"]["warnings"] and s["health"]["inner_mismatch_max_db"] > -20.0


# --------------------------------------------------------------------------- an internal reference (19.2)
def internal_rig(make_rig, **changes):
    return make_rig(**{"channels__primary": None, "channels__reference": None, "control__reference": "internal",
                       "control__track_hz": 15, **FAST, **changes})


@pytest.mark.parametrize("changes, message", [
    ({"control__frequency_hz": [140, 280]}, "control.reference: an internal reference tracks one tone: "
                                           "control.frequency_hz is a list"),
    ({"control__track_hz": 300}, r"control.track_hz: 280 \+- 300 Hz must stay above 0 and within 0.4 x the control "
                                 r"rate \(480 Hz\), the controller's pass band"),
    ({"control__track_hz": -1}, "control.track_hz"),
])
def test_the_rig_keys_of_an_internal_reference_are_checked(make_rig, changes, message):
    with pytest.raises(RigError, match=message):
        internal_rig(make_rig, **{"control__taps": 6, **changes})


def test_a_tracked_band_is_a_tones(make_rig):
    with pytest.raises(RigError, match="control.track_hz: a tracked band is a tone's: control.reference is "
                                       "broadband"):
        make_rig(control__reference="broadband", control__track_hz=10)
    rig = internal_rig(make_rig)
    assert (rig.control.source, rig.control.reference, rig.control.track_hz) == ("internal", "tonal", 15.0)


def test_the_tracker_locks_on_the_inner_mics_tone_and_follows_a_glide():
    """The frequency-locked loop starts at f0 and locks on a tone 8 Hz off within a second (every mic's phase
    and level its own, noise 40 dB under, and the loudspeakers' tone at the loop's own frequency in the mics,
    as under control) within 0.02 Hz in 2 s; then follows a glide of 20 Hz in 60 s within 0.02 Hz (its integral
    learns the rate)."""
    from anc_audio.control.controller import tracker

    rate, n_i = 1200.0, 4
    rng = np.random.default_rng(5)
    tr = tracker(280.0, 15.0, rate, n_i)
    amp, phase = rng.uniform(0.5, 1.5, n_i), rng.uniform(0, 2 * np.pi, n_i)
    N = int(70 * rate)
    t = np.arange(N) / rate
    f = np.where(t < 10, 272.0, np.minimum(272.0 + (t - 10) / 3.0, 292.0))  # 272 Hz, then 20 Hz over 60 s
    psi = 2 * np.pi * np.cumsum(f) / rate
    got = np.zeros(N)
    for n in range(N):
        loop = np.sin(tr.state[kernels.TR_PHASE])  # the loudspeakers' field follows the synthesised tone
        mics = amp * np.sin(psi[n] + phase) + 0.5 * loop + 0.01 * rng.standard_normal(n_i)
        reference_kernels.track(tr, mics, n_i)
        got[n] = tr.state[kernels.TR_OMEGA] * rate / (2 * np.pi)
    err = np.abs(got - f)
    assert err[int(2.0 * rate):int(10 * rate)].max() < 0.02, err[int(2.0 * rate):int(10 * rate)].max()
    assert err[int(12 * rate):].max() < 0.02, err[int(12 * rate):].max()


def test_paths_are_fitted_over_the_tracked_band(make_rig, scene_cache, tmp_path):
    """With control.track_hz the FIRs match H_p, H_i and G across f0 +- track_hz, not only at f0."""
    from anc_audio.calibration import paths as cal_paths

    rig = internal_rig(make_rig)
    cal = calibrate(rig, open_backend(rig, cache_dir=scene_cache), tmp_path / "cal", figures=False,
                    say=lambda s: None)
    f = cal.frequencies
    band = np.flatnonzero((f >= 265) & (f <= 295))
    narrow = cal_paths.from_stages({**cal.rig, "control": {**cal.rig["control"], "track_hz": 0.0}},
                                   cal.stages["present"], cal.stages["removed"])
    wide, tight = cal.fir_errors(band), narrow.fir_errors(band)
    for k in ("G", "H_i", "H_p"):
        assert wide[k] < 0.05 and wide[k] < tight[k] / 2, (k, wide, tight)
    assert cal.estimation_error is None  # no primary output, no reference: the primary's field not measured


def test_an_internal_reference_controls_a_steady_and_a_gliding_tone(make_rig, scene_cache, tmp_path):
    """Within 2 dB (truth) of the electric reference's run on a steady tone; on a tone gliding from 270 to
    290 Hz over 60 s, at least 10 dB (truth: the residual against the primary's scattered field alone, in the
    same last 20 s) with the loop at 290 Hz at the end. Nothing measured reads the scattered field without a
    reference (no measured keys, no health); the estimate's power in the band says how the controller did."""
    from anc_audio import monitor
    from anc_audio.backends.events import Event

    rig = internal_rig(make_rig)
    cal = calibrate(rig, open_backend(rig, cache_dir=scene_cache), tmp_path / "cal", figures=False,
                    say=lambda s: None)
    steady = monitor.run(rig, open_backend(rig, cache_dir=scene_cache), cal, duration_s=30.0, before_s=4.0,
                         display=False).summary
    electric = make_rig(**FAST)
    ecal = calibrate(electric, open_backend(electric, cache_dir=scene_cache), tmp_path / "ecal", figures=False,
                     say=lambda s: None)
    e = monitor.run(electric, open_backend(electric, cache_dir=scene_cache), ecal, duration_s=30.0, before_s=4.0,
                    display=False).summary
    red = steady["reduction_db"]
    assert steady["state"] == "adapting" and steady["reference_source"] == "internal"
    assert abs(red["truth_mean"] - e["reduction_db"]["truth_mean"]) < 2.0, (red, e["reduction_db"])
    assert "measured_mean" not in red and "measured_reliable" not in red and steady["health"] is None
    assert red["estimated_mean"] > 20 and abs(steady["tracked_hz"] - 280.0) < 0.05
    glide = [Event(at_s=0.0, kind="primary_frequency", hz=270.0),
             Event(at_s=4.0, kind="primary_frequency", hz=290.0, over_s=60.0)]
    s = monitor.run(rig, open_backend(rig, cache_dir=scene_cache), cal, duration_s=64.0, before_s=4.0,
                    after_s=20.0, display=False, events=glide).summary
    assert s["state"] == "adapting" and s["reduction_db"]["truth_mean"] >= 10.0, s["reduction_db"]
    assert abs(s["tracked_hz"] - 290.0) < 0.1


def test_an_acoustic_calibration_goes_out_and_back_with_its_reference_mic(calibrated, tmp_path):
    """SOFA and WAV carry the reference mic as the last receiver; identify --from sets it apart again, and the
    feedback FIRs come back as they were."""
    pytest.importorskip("sofar")
    pytest.importorskip("soundfile")
    from anc_audio.calibration import identify_from
    from anc_audio.calibration.exchange import export

    rig, cal = calibrated["acoustic"]
    tf, _ = export(cal.folder, sofa=tmp_path / "acoustic.sofa")
    (wav,) = export(cal.folder, wav=tmp_path / "wav")
    for source, out in ((tf, "from-tf"), (wav, "from-wav")):
        back = identify_from(source, rig, tmp_path / out, lam=1e-3, figures=False, say=lambda line: None)
        ref = back.stages["present"].reference_frf
        assert ref is not None and back.stages["present"].frf.shape == cal.stages["present"].frf.shape
        i = cal.f0_index
        assert np.abs(ref[i] - cal.stages["present"].reference_frf[i]).max() < 1e-5 * np.abs(ref[i]).max()
        np.testing.assert_allclose(back.firs["F"].response([280.0]), cal.firs["F"].response([280.0]), rtol=1e-4)


# ------------------------------------------------------------------ issue 27: the reference lost
def test_a_dead_acoustic_reference_mic_fades_the_loudspeakers_and_holds_control(calibrated, scene_cache, tmp_path):
    """Its reference neutralised, a dead mic reads x = -F u: the loudspeakers' own sound. The kernel fades them at
    once (the input flat: FLAT_S, then the 50 ms fade), the run holds control and names the reference; the health
    compares nothing without a reference (it read +2988.7 dB, "the body moved"), and the measured and estimated
    reductions, read against that reference, are null with their reason."""
    from anc_audio import monitor
    from anc_audio.backends.events import Event
    from anc_audio.control.controller import FADE_S, FLAT_S
    from anc_audio.control.slots import LOG_PEAK

    rig, cal = calibrated["acoustic"]
    res = monitor.run(rig, open_backend(rig, cache_dir=scene_cache), cal, duration_s=16.0, display=False,
                      events=[Event(at_s=8.0, kind="dead_mic", channel=rig.channels.reference)])
    s, ctl = res.summary, res.controller
    assert s["state"] == "held" and [h["lost"] for h in s["holds"]] == ["reference"]
    assert s["holds"][0]["why"] == (f"the reference (input {rig.channels.reference}) is dead: nothing to drive the "
                                    "loudspeakers from")
    red = s["reduction_db"]
    assert red["measured_mean"] is None and red["estimated_mean"] is None and not red["measured_reliable"]
    assert "control held from" in red["measured_unreliable_because"]
    assert abs(red["truth_mean"]) < 0.5  # the loudspeakers silent: the scattered field as it was
    assert s["health"]["warnings"] == [] and s["health"]["windows_skipped_for_the_reference"] > 0
    t = np.arange(ctl.block) * ctl.block_s
    silent = t >= 8.0 + FLAT_S + FADE_S + 3 * ctl.block_s
    assert np.all(ctl.log[:ctl.block][silent, LOG_PEAK] == 0.0)


@pytest.mark.parametrize("events, lost", [
    ([("primary_frequency", {"hz": 400.0, "over_s": 2.0})], "the tracked tone left 260-300 Hz"),
    ([("primary_off", {})], "the tracked tone at the inner mics is "),
    ([("primary_frequency", {"hz": 0.001, "over_s": 2.0})], "the tracked tone left 260-300 Hz"),
])
def test_an_internal_reference_that_loses_its_tone_holds_control_and_says_so(make_rig, scene_cache, tmp_path,
                                                                            events, lost):
    """The primary glides beyond control.track_hz, stops, or goes to nothing: the loop at its edge, or the tone at
    the inner mics 20 dB under its level at the start of control; control held, the estimate null, the truth
    (the residual over the primary's scattered field, which is gone) null with why; it read 83 dB, -2905 dB."""
    from anc_audio import monitor
    from anc_audio.backends.events import Event

    rig = internal_rig(make_rig)
    cal = calibrate(rig, open_backend(rig, cache_dir=scene_cache), tmp_path / "cal", figures=False,
                    say=lambda s: None)
    s = monitor.run(rig, open_backend(rig, cache_dir=scene_cache), cal, duration_s=20.0, display=False,
                    events=[Event(at_s=10.0, kind=k, **kw) for k, kw in events]).summary
    assert s["state"] == "held" and s["holds"][0]["lost"] == "tone" and s["holds"][0]["why"].startswith(lost), s
    red = s["reduction_db"]
    assert red["estimated_mean"] is None and red["truth_mean"] is None
    assert red["truth_null_because"].startswith("the primary's scattered field in the last window is ")
    assert s["converged_after_s"] is None


def test_a_long_run_whose_health_compares_nothing_still_writes_every_block(calibrated, scene_cache, tmp_path):
    """The reference mic dead from 10 s of 100 (past the rings' 65 s): the health compares no window (nothing
    predicts the primary's part), and the log's rows, which wait for its columns, wait at most half a ring:
    none is lost."""
    from anc_audio import monitor
    from anc_audio.backends.events import Event

    rig, cal = calibrated["acoustic"]
    res = monitor.run(rig, open_backend(rig, cache_dir=scene_cache), cal, duration_s=100.0, display=False,
                      out_dir=tmp_path / "run", events=[Event(at_s=10.0, kind="dead_mic",
                                                              channel=rig.channels.reference)])
    rows = np.loadtxt(tmp_path / "run" / "log.csv", delimiter=",", skiprows=1)
    assert res.summary["log_blocks_lost"] == 0 and len(rows) == res.controller.block
    assert res.controller.log.shape[0] < res.controller.block  # the ring wrapped
    assert res.summary["holds"][0]["lost"] == "reference"
    assert res.summary["health"]["windows_skipped_for_the_reference"] > 100
