"""The loopback simulator's physics: paths, latency, noise, truth taps, body, temperature and faults."""

import numpy as np
import pytest

from anc_audio.backends.simulator import PRIMARY_DRIVE, P_REF, STUCK_AT, Simulator, loudspeaker_response
from anc_audio.errors import DeviceError, SceneError

FS = 48000


@pytest.fixture
def sim(make_rig, scene_cache):
    return Simulator(make_rig(), noise=False, cache_dir=scene_cache)


def run(sim, drive, blocks=256):
    """Process `drive` (frames x outputs) in blocks of the given lengths; the recordings, concatenated."""
    sizes = [blocks] * (len(drive) // blocks + 1) if np.isscalar(blocks) else blocks
    out, pos = [], 0
    for b in sizes:
        if pos >= len(drive):
            break
        out.append(sim.process(drive[pos:pos + b]).copy())
        pos += b
    return np.concatenate(out)


def expected_response(sim, f, mic, actuator, present=True):
    """What theory says the mic records per unit drive of an actuator: the scene, the loudspeaker,
    gains and the converter latency."""
    sc = sim.rig.scene
    tr = sim.scene_transfer
    T = (tr.present if present else tr.removed)[:, mic, actuator]
    T = np.interp(f, tr.frequencies, T.real) + 1j * np.interp(f, tr.frequencies, T.imag)
    qdot = sc.loudspeaker_pa_at_1m * 4 * np.pi / sc.density
    return (T * qdot * sim.loudspeaker_gain[actuator] * loudspeaker_response(f, sc.loudspeaker_band_hz)
            * sim.mic_scale[mic] * np.exp(-2j * np.pi * f * sim.latency_samples / FS))


def dtft(x, f):
    return np.exp(-2j * np.pi * np.outer(f, np.arange(len(x))) / FS) @ x


def test_an_impulse_reaches_every_mic_with_the_scenes_response(sim):
    drive = np.zeros((FS // 4, sim.outputs), np.float32)
    f = sim.frequencies[(sim.frequencies >= 40) & (sim.frequencies <= 600)]
    for a in range(sim.actuators):
        drive[:] = 0
        drive[0, a] = 1.0
        rec = run(sim, drive)
        for m in range(sim.mics):
            want = expected_response(sim, f, m, a)
            got = dtft(rec[:, sim._mic_cols[m]].astype(float), f)
            assert np.abs(got - want).max() < 0.01 * np.abs(want).max(), (a, m)


def test_with_the_body_removed_the_mics_record_the_free_field(sim):
    """Against the free-field Green's function written out here, not the scene's."""
    sim.remove_body()
    sc = sim.rig.scene
    drive = np.zeros((FS // 4, sim.outputs), np.float32)
    drive[0, 1] = 1.0
    rec = run(sim, drive)
    f = np.arange(40.0, 601.0, 20.0)
    for m, pos in enumerate(np.concatenate([sc.inner, sc.outer])):
        r = np.linalg.norm(pos - sc.actuators[1])
        green = sc.density * np.exp(-2j * np.pi * f * r / sc.speed_of_sound) / (4 * np.pi * r)
        qdot = sc.loudspeaker_pa_at_1m * 4 * np.pi / sc.density
        want = (green * qdot * sim.loudspeaker_gain[1] * loudspeaker_response(f, sc.loudspeaker_band_hz)
                * sim.mic_scale[m] * np.exp(-2j * np.pi * f * sim.latency_samples / FS))
        got = dtft(rec[:, sim._mic_cols[m]].astype(float), f)
        assert np.abs(got - want).max() < 0.01 * np.abs(want).max()
        # and the band-limited impulse peaks at the direct sound plus the latency
        peak = np.argmax(np.abs(rec[:, sim._mic_cols[m]]))
        assert abs(peak - (sim.latency_samples + r / sc.speed_of_sound * FS)) <= 3


@pytest.mark.parametrize("noise", [False, True])
def test_output_is_the_same_for_any_block_size(make_rig, scene_cache, noise):
    drive = (0.1 * np.random.default_rng(0).standard_normal((12000, 4))).astype(np.float32)
    ref = run(Simulator(make_rig(), noise=noise, cache_dir=scene_cache, max_frames=12000), drive, 12000)
    rng = np.random.default_rng(1)
    cuts = np.diff(np.r_[0, np.sort(rng.choice(np.arange(1, 12000), 40, replace=False)), 12000])
    for blocks in (64, 256, 1000, list(cuts)):
        sim = Simulator(make_rig(), noise=noise, cache_dir=scene_cache, max_frames=12000)
        assert np.abs(run(sim, drive, blocks) - ref).max() < 1e-6, blocks


def test_truth_taps_add_up_to_the_recording(sim):
    rng = np.random.default_rng(2)
    drive = (0.2 * rng.standard_normal((9600, sim.outputs))).astype(np.float32)
    run(sim, drive[:2000])
    sim.record_truth()
    rec = run(sim, drive[2000:], 333)[:, sim._mic_cols]
    truth = sim.read_truth()
    total = truth["incident"] + truth["scattered"] + truth["actuators"]
    assert total.shape == rec.shape
    assert np.abs(total * sim.mic_scale - rec).max() < 1e-6
    # each part is really its own: the scattered field is that of the primary alone
    assert np.abs(truth["scattered"]).max() > 0.05 * np.abs(truth["incident"]).max()
    sim.remove_body()
    sim.record_truth()
    run(sim, drive[:4000])
    truth = sim.read_truth()
    assert np.abs(truth["scattered"][2000:]).max() == 0.0
    assert np.abs(truth["incident"]).max() > 0


def test_the_primary_field_and_the_reference_input(make_rig, scene_cache):
    """1 Pa peak at the body centre for the nominal drive; the reference is that drive, delayed by the latency."""
    rig = make_rig(channels__primary=None)
    sim = Simulator(rig, noise=False, cache_dir=scene_cache)
    assert sim.primary_internal
    sim.remove_body()
    sim.record_truth()
    rec = run(sim, np.zeros((FS, sim.outputs), np.float32))
    ref = rec[:, 7].astype(float)
    n = np.arange(FS)
    drive = PRIMARY_DRIVE * np.sin(2 * np.pi * 280.0 * n / FS)
    L = sim.latency_samples
    assert np.abs(ref[L:] - drive[:-L]).max() < 1e-6
    # the incident field at a mic: 1 Pa at the centre, times centre distance / mic distance
    inc = sim.read_truth()["incident"][FS // 2:]
    sc = rig.scene
    d0 = np.linalg.norm(sc.primary.position)
    for m, pos in enumerate(np.concatenate([sc.inner, sc.outer])):
        r = np.linalg.norm(np.asarray(sc.primary.position) - pos)
        gain = sim.loudspeaker_gain[-1] * abs(loudspeaker_response([280.0], sc.loudspeaker_band_hz)[0])
        assert np.abs(inc[:, m]).max() == pytest.approx(gain * d0 / r, rel=0.01)


def test_the_primary_follows_its_output_channel(sim):
    drive = np.zeros((4800, sim.outputs), np.float32)
    assert not sim.primary_internal
    silent = run(sim, drive)
    assert np.abs(silent).max() == 0.0
    drive[0, 3] = 1.0
    rec = run(sim, drive)
    assert np.abs(rec[:, :7]).max() > 1e-4 and rec[sim.latency_samples, 7] == 1.0


def test_noise_levels_are_those_of_an_anechoic_chamber(make_rig, scene_cache):
    sim = Simulator(make_rig(), noise=True, cache_dir=scene_cache)
    rec = run(sim, np.zeros((4 * FS, sim.outputs), np.float32))[:, :7]
    pa_rms = np.sqrt(np.mean((rec / sim.mic_scale) ** 2, axis=0))
    db = 20 * np.log10(pa_rms / P_REF)
    # 30 dB SPL of background; the self-noise adds 0.01 dB in the simulated band
    assert np.allclose(db, 30.0, atol=0.3)
    # independent from mic to mic
    c = np.corrcoef(rec.T)
    assert np.abs(c[~np.eye(7, dtype=bool)]).max() < 0.05


def test_gains_differ_by_up_to_the_rigs_spread(sim, make_rig, scene_cache):
    for g in (sim.loudspeaker_gain, sim.mic_gain):
        db = 20 * np.log10(g)
        assert np.all(np.abs(db) <= 1.0) and np.ptp(db) > 0.1
    flat = Simulator(make_rig(scene__gain_spread_db=0.0), noise=False, cache_dir=scene_cache)
    assert np.all(flat.mic_gain == 1.0) and np.all(flat.loudspeaker_gain == 1.0)


def test_a_dead_mic_is_flat_and_a_clipping_one_sits_at_full_scale(make_rig, scene_cache):
    sim = Simulator(make_rig(), noise=True, cache_dir=scene_cache)
    drive = (0.3 * np.random.default_rng(4).standard_normal((9600, sim.outputs))).astype(np.float32)
    sim.inject_fault("dead_mic", channel=2)
    sim.inject_fault("clipping", channel=6, gain_db=40.0)
    rec = run(sim, drive)
    assert np.all(rec[:, 1] == 0.0)
    assert np.abs(rec[:, 0]).max() > 0
    clipped = np.abs(rec[:, 5]) == 1.0
    assert clipped.mean() > 0.1 and np.abs(rec[:, 5]).max() == 1.0
    sim.clear_faults()
    rec = run(sim, drive)
    assert np.abs(rec[:, 1]).max() > 0 and np.abs(rec[:, 5]).max() < 1.0
    with pytest.raises(DeviceError, match="input channel 9 is not a mic or the reference of rig sphere-test"):
        sim.inject_fault("dead_mic", channel=9)
    # a stuck converter reads one value; a dead mic with a preamp's hiss reads only that noise
    sim.inject_fault("stuck_mic", channel=3)
    sim.inject_fault("dead_mic", channel=4, noise_dbfs=-80.0)
    rec = run(sim, drive)
    assert np.all(rec[:, 2] == np.float32(STUCK_AT))
    assert 20 * np.log10(np.sqrt(np.mean(rec[:, 3].astype(float) ** 2))) == pytest.approx(-80.0, abs=0.3)
    with pytest.raises(ValueError, match="fault 'smoke'"):
        sim.inject_fault("smoke")


def test_warmer_air_makes_every_path_faster(make_rig, scene_cache):
    """T(f; c') = T(f c / c'; c): checked against the scene computed at the new temperature."""
    sim = Simulator(make_rig(), noise=False, cache_dir=scene_cache)
    sim.set_temperature(30.0)
    warm = Simulator(make_rig(scene__temperature_c=30.0), noise=False, cache_dir=scene_cache)
    drive = np.zeros((FS // 4, sim.outputs), np.float32)
    drive[0, 0] = 1.0
    a, b = run(sim, drive), run(warm, drive)
    f = np.arange(40.0, 601.0, 20.0)
    for m in range(7):
        want = dtft(b[:, m].astype(float), f)
        assert np.abs(dtft(a[:, m].astype(float), f) - want).max() < 0.01 * np.abs(want).max()
    # 10 degrees are 1.7 % on c: far more than the tolerance
    cold = run(Simulator(make_rig(), noise=False, cache_dir=scene_cache), drive)
    assert np.abs(dtft(cold[:, 4].astype(float), f) - dtft(b[:, 4].astype(float), f)).max() > \
        0.05 * np.abs(dtft(b[:, 4].astype(float), f)).max()


def test_the_body_comes_back_a_few_millimetres_off(make_rig, scene_cache):
    sim = Simulator(make_rig(), noise=False, cache_dir=scene_cache)
    moved = Simulator(make_rig(scene__body={"shape": "sphere", "radius": 0.3, "center": [0.005, 0.0, 0.0]}),
                      noise=False, cache_dir=scene_cache)
    sim.remove_body()
    sim.insert_body(offset_m=(0.005, 0.0, 0.0))
    assert sim.body_present
    drive = (0.2 * np.random.default_rng(5).standard_normal((4800, sim.outputs))).astype(np.float32)
    drive[:, 3] = 0  # the moved rig's primary is normalised at the moved centre: compare the actuators only
    a, b = run(sim, drive), run(moved, drive)
    assert np.abs(a - b).max() < 1e-6
    assert np.abs(a - run(Simulator(make_rig(), noise=False, cache_dir=scene_cache), drive)).max() > 1e-4
    sim.insert_body()  # back where it was
    assert np.allclose(sim.body_offset_m, 0.0)
    fresh = Simulator(make_rig(), noise=False, cache_dir=scene_cache)
    assert np.array_equal(sim.paths.actuators, fresh.paths.actuators)


def test_bad_settings_are_refused(make_rig, scene_cache):
    with pytest.raises(SceneError, match=r"scene.latency_s: 1 ms is below the simulator's resampling delay of "
                                         r"2\.46 ms"):
        Simulator(make_rig(scene__latency_s=0.001), cache_dir=scene_cache)
    sim = Simulator(make_rig(), cache_dir=scene_cache)
    with pytest.raises(DeviceError, match="drive has 3 channels, the simulated device 4 outputs"):
        sim.process(np.zeros((16, 3), np.float32))
