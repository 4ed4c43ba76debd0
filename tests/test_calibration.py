"""Calibration on the simulator: G and the paths against the scene, quality gates, storage, rig matching."""

import json

import numpy as np
import pytest

from anc_audio import cli
from anc_audio.backends import open_backend
from anc_audio.backends.simulator import loudspeaker_response
from anc_audio.calibration import calibrate, identify_folder, store
from anc_audio.calibration.fit import chain_response
from anc_audio.calibration.identify import identify_band
from anc_audio.errors import CalibrationError

FAST = {"calibration__sweep_s": 1.0, "calibration__tail_s": 0.3}


def run_calibration(make_rig, scene_cache, out, noise=False, faults=(), lam=None, **changes):
    rig = make_rig(**{**FAST, **changes})
    backend = open_backend(rig, noise=noise, cache_dir=scene_cache)
    for kind, kwargs in faults:
        backend.simulator.inject_fault(kind, **kwargs)
    return rig, backend, calibrate(rig, backend, out, lam=lam, figures=False)


def test_noise_free_G_equals_the_simulators_and_the_paths_match_at_f0(make_rig, scene_cache, tmp_path):
    """The measurement recovers the rig: G from the measured FRFs against G from the simulator's own
    transfer matrices (which test_simulator holds to the scene within 1 %), same lambda."""
    rig, backend, cal = run_calibration(make_rig, scene_cache, tmp_path / "cal", lam=1e-3)
    sim = backend.simulator
    n_i, A = 4, 3
    f = cal.frequencies
    block = np.exp(-2j * np.pi * f * rig.device.blocksize / rig.device.samplerate_hz)[:, None, None]
    present, removed = sim.transfer(f, present=True) * block, sim.transfer(f, present=False) * block
    G_sim = identify_band(present[:, :n_i, :A], present[:, n_i:, :A] - removed[:, n_i:, :A], 1e-3)[0]
    err = np.linalg.norm(cal.G - G_sim, axis=(1, 2)) / np.linalg.norm(G_sim, axis=(1, 2))
    assert err.max() < 0.01
    # the paths at the control rate: the simulator's response x stream block x controller chain, at f0
    i = cal.f0_index
    chain = chain_response(f[i:i + 1], 48000, 1200)[0]
    for name, T in (("H_p", present[i, :n_i, :A]), ("H_i", removed[i, n_i:, :A])):
        got = cal.firs[name].response(f[i:i + 1])[0]
        assert np.linalg.norm(got - chain * T) < 0.01 * np.linalg.norm(chain * T), name
    # and the simulator's response is the scene's (loudspeaker, gains and latency aside), within 1 %
    tr = sim.scene_transfer
    j = int(np.searchsorted(tr.frequencies, 280.0))
    sc = rig.scene
    qdot = sc.loudspeaker_pa_at_1m * 4 * np.pi / sc.density
    model = (tr.present[j, :, :A] * qdot * sim.loudspeaker_gain[:A] * sim.mic_scale[:, None]
             * loudspeaker_response([280.0], sc.loudspeaker_band_hz)[0]
             * np.exp(-2j * np.pi * 280.0 * sim.latency_samples / 48000))
    assert np.abs(sim.transfer([280.0], present=True)[0, :, :A] - model).max() < 0.01 * np.abs(model).max()


def test_identify_reproduces_the_stored_firs_bit_for_bit(make_rig, scene_cache, tmp_path):
    out = tmp_path / "cal"
    rig, _, cal = run_calibration(make_rig, scene_cache, out, noise=True)
    with np.load(out / "paths.npz") as z:
        before = {k: z[k].copy() for k in z.files}
    identify_folder(out, figures=False)
    with np.load(out / "paths.npz") as z:
        assert sorted(z.files) == sorted(before)
        for k in z.files:
            assert np.array_equal(z[k], before[k]), k
    # another lambda gives other FIRs, and the unregularised error is the one stored
    again = identify_folder(out, lam="none", figures=False)
    assert not np.array_equal(again.firs["G"].taps, before["G:taps"])
    assert again.estimation_error == pytest.approx(cal.estimation_error_unregularized)


def test_a_dead_mic_is_refused_by_name(make_rig, scene_cache, tmp_path):
    with pytest.raises(CalibrationError, match=r"stage present: input 3 \(a mic\) has an SNR of -inf dB, under 10 dB"):
        run_calibration(make_rig, scene_cache, tmp_path / "cal", noise=True,
                        faults=[("dead_mic", {"channel": 3})])
    assert not (tmp_path / "cal").exists()  # nothing half-written


def test_clipping_is_retaken_lower_or_refused(make_rig, scene_cache, tmp_path):
    # 12 dB of preamp overdrive on input 5: the -12 dBFS sweeps clip it, 6 or 12 dB lower they do not
    _, _, cal = run_calibration(make_rig, scene_cache, tmp_path / "a", noise=True,
                                faults=[("clipping", {"channel": 5, "gain_db": 24.0})])
    assert any("input 5 clipped" in n and "retaken 6 dB lower" in n for n in cal.notes)
    with pytest.raises(CalibrationError, match=r"input 5 clips \(peak at or above -1 dBFS\) even with the sweep at "
                                               r"-24 dBFS RMS: lower the preamp gain of input 5"):
        run_calibration(make_rig, scene_cache, tmp_path / "b", noise=True,
                        faults=[("clipping", {"channel": 5, "gain_db": 60.0})])


def test_an_xrun_during_a_take_is_retaken(make_rig, scene_cache, tmp_path):
    _, _, clean = run_calibration(make_rig, scene_cache, tmp_path / "a")
    _, _, cal = run_calibration(make_rig, scene_cache, tmp_path / "b", faults=[("xrun", {})])
    assert any("xrun" in n and "retaken" in n for n in cal.notes)
    assert np.allclose(cal.G, clean.G, rtol=0, atol=1e-6 * np.abs(clean.G).max())


def test_a_calibration_is_refused_by_a_rig_it_does_not_fit(make_rig, scene_cache, tmp_path):
    out = tmp_path / "cal"
    rig, _, _ = run_calibration(make_rig, scene_cache, out)
    assert store.load(out, rig).estimation_error >= 0
    cases = [
        ({"channels__inner": ["2-5"], "channels__outer": ["6-8"], "channels__reference": 1},
         r"calibrated with channels.inner = \[1, 2, 3, 4\], but rig sphere-test has \[2, 3, 4, 5\]"),
        ({"device__samplerate_hz": 44100, "control__rate_hz": 1050},
         r"calibrated with control.rate_hz = 1200.0, but rig sphere-test has 1050.0"),
        ({"scene__temperature_c": 25.0}, r"calibrated with scene.temperature_c = 20.0, but rig sphere-test has 25.0"),
    ]
    for changes, message in cases:
        with pytest.raises(CalibrationError, match=message):
            store.load(out, make_rig(**{**FAST, **changes}))


def test_stages_one_at_a_time(make_rig, scene_cache, tmp_path):
    rig = make_rig(**FAST)
    backend = open_backend(rig, noise=False, cache_dir=scene_cache)
    out = tmp_path / "cal"
    assert calibrate(rig, backend, out, stage="present", figures=False) is None
    with pytest.raises(CalibrationError, match="only stages \\['present'\\] were measured"):
        store.load(out, rig)
    cal = calibrate(rig, backend, out, stage="removed", figures=False)
    full = calibrate(rig, backend, tmp_path / "full", figures=False)
    assert np.allclose(cal.G, full.G, atol=1e-6 * np.abs(full.G).max())


def test_the_command_writes_its_summary(make_rig, scene_cache, tmp_path, monkeypatch):
    rig = make_rig(**FAST)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "summary.json"
    monkeypatch.setattr(cli, "load_rig", lambda name: rig)
    import anc_audio.backends.simulator as simulator

    real = simulator.Simulator.__init__
    monkeypatch.setattr(simulator.Simulator, "__init__",
                        lambda self, r, **kw: real(self, r, **{**kw, "cache_dir": scene_cache}))
    assert cli.main(["calibrate", "sphere-test", "--json", str(out)]) == 0
    s = json.loads(out.read_text())
    for key in ("frequency_hz", "estimation_error", "estimation_error_unregularized", "lambda", "snr_db_min",
                "measurement_seconds", "wall_seconds"):
        assert key in s
    assert s["frequency_hz"] == 280.0 and s["measurement_seconds"] > 0
    assert (tmp_path / "calibrate" / "sphere-test" / "calibration.yaml").is_file()
    assert (tmp_path / "calibrate" / "sphere-test" / "scattered.png").is_file()
    assert cli.main(["identify", "calibrate/sphere-test", "--lambda", "none", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["lambda"]["method"] == "none"


@pytest.mark.slow
def test_paper_config3_with_its_default_noise(tmp_path):
    rig = cli.load_rig("paper-config3")
    cal = calibrate(rig, open_backend(rig), tmp_path / "cal", figures=False)
    assert cal.estimation_error <= 0.30
    assert cal.estimation_error_unregularized > cal.estimation_error
    assert cal.snr_db_min > 30


def test_interleaved_sweeps_measure_the_same_paths_in_less_time(make_rig, scene_cache, tmp_path):
    _, _, seq = run_calibration(make_rig, scene_cache, tmp_path / "a", lam=1e-3)
    _, _, mix = run_calibration(make_rig, scene_cache, tmp_path / "b", lam=1e-3, calibration__method="interleaved")
    assert mix.measurement_seconds < 0.7 * seq.measurement_seconds
    band = (seq.frequencies >= 100) & (seq.frequencies <= 500)
    for name in ("present", "removed"):
        a, b = seq.stages[name].frf[band, :, :3], mix.stages[name].frf[band, :, :3]
        assert np.abs(a - b).max() < 0.01 * np.abs(a).max()


def test_calibration_settings_are_checked(make_rig):
    from anc_audio.errors import RigError

    with pytest.raises(RigError, match=r"calibration.band_hz: \[300, 600\] Hz must contain the control frequency "
                                       r"280 Hz"):
        make_rig(calibration__band_hz=[300, 600])
    with pytest.raises(RigError, match=r"calibration.method: 'fast' is not one of: sequential, interleaved"):
        make_rig(calibration__method="fast")


def test_broadband_paths_are_fitted_over_the_band(make_rig, scene_cache, tmp_path):
    rig, backend, cal = run_calibration(make_rig, scene_cache, tmp_path / "cal", lam=1e-3,
                                        control__reference="broadband", control__taps=48)
    f = cal.frequencies
    band = (f >= 60.0) & (f <= 0.4 * 1200)
    chain = chain_response(f[band], 48000, 1200)[:, None, None]
    for name, target in (("H_i", cal.H_i[band] * chain), ("H_p", cal.H_p[band] * chain)):
        got = cal.firs[name].response(f[band])
        err = np.linalg.norm(got - target, axis=(1, 2)) / np.linalg.norm(target, axis=(1, 2))
        assert np.median(err) < 0.02, (name, np.median(err))


def test_a_calibration_is_refused_through_another_backend(make_rig, scene_cache, tmp_path):
    out = tmp_path / "cal"
    rig, backend, _ = run_calibration(make_rig, scene_cache, out)
    assert store.load(out, rig, backend).estimation_error >= 0

    class OtherCard:
        name = "Scarlett 18i20"

    with pytest.raises(CalibrationError, match=r"measured through LoopbackBackend 'loopback simulator', now run "
                                               r"through OtherCard 'Scarlett 18i20': the round trip differs"):
        store.load(out, rig, OtherCard())


def _per_source_residual(T, ref):
    """Per source (last axis): ||T - s ref|| / ||T|| over every frequency and mic, s the best complex gain."""
    out = []
    for i in range(T.shape[2]):
        t, r = T[:, :, i].ravel(), ref[:, :, i].ravel()
        s = np.vdot(r, t) / np.vdot(r, r)
        out.append(np.linalg.norm(t - s * r) / np.linalg.norm(t))
    return np.array(out)


def test_sequential_sweeps_window_the_loudspeakers_distortion_away(make_rig, scene_cache, tmp_path):
    """Loudspeakers with 10 % of 2nd and 3rd harmonic at full scale, swept at -6 dBFS: the deconvolved and
    windowed FRFs are the linear rig's up to one gain per source (the fundamental's compression at that
    level, which any linear measurement at that level reads), where the spectrum of the take over the
    drive's carries the harmonics into them, frequency by frequency."""
    from anc_audio.calibration.measure import Measurement
    from anc_audio.dsp.sweep import exponential_sweep

    cal = {**FAST, "calibration__level_dbfs": -6.0}
    linear_rig, rig = make_rig(**cal), make_rig(**cal, scene__loudspeaker_thd=0.1)
    linear = calibrate(linear_rig, open_backend(linear_rig, cache_dir=scene_cache), tmp_path / "linear",
                       figures=False, say=lambda line: None)
    backend = open_backend(rig, cache_dir=scene_cache)
    distorted = calibrate(rig, backend, tmp_path / "thd", figures=False, say=lambda line: None)
    L, D = linear.stages["present"], distorted.stages["present"]
    A = len(rig.channels.actuators)
    assert not any("clipped" in note for note in distorted.notes)  # every sweep at -6 dBFS: the drive known
    windowed = _per_source_residual(D.frf[:, :, :A + 1], L.frf[:, :, :A + 1])
    assert windowed.max() < 0.005, windowed  # measured 0.0003-0.0004 (the noise); the ratio: 0.100
    # the same takes as the ratio of the whole take's spectrum over the drive's (plain DTFTs)
    m = Measurement(rig, backend, print)
    sweep = exponential_sweep(m.f1, m.f2, rig.calibration.sweep_s, m.rate, rig.calibration.level_dbfs)
    ratio = np.zeros_like(D.frf[:, :, :A + 1])
    for i, src in enumerate(m.sources):
        rec = D.recordings[src.name][:, m.mic_cols].astype(float)
        E = np.exp(-2j * np.pi * np.outer(m.frequencies, np.arange(len(rec))) / m.rate)
        ratio[:, :, i] = (E @ rec) / (E[:, :len(sweep)] @ sweep)[:, None]
    plain = _per_source_residual(ratio, L.frf[:, :, :A + 1])
    assert plain.min() > 10 * windowed.max(), (plain, windowed)
    # G maps fields to fields: a gain per source scales T_in and S_out alike, and G does not see it
    assert distorted.estimation_error == pytest.approx(linear.estimation_error, rel=0.1)
