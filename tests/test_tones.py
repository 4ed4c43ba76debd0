"""Several tones at once (a machine's harmonics): `control.frequency_hz: [140, 280, 420]`."""

import numpy as np
import pytest

from anc_audio.errors import RigError

TONES = [140.0, 280.0, 420.0]


@pytest.mark.parametrize("changes, message", [
    ({"control__frequency_hz": TONES, "control__taps": 5},
     "control.taps: 5 taps cannot match 3 tones: give at least 2 per tone (6)"),
    ({"control__frequency_hz": TONES, "control__taps": 4},
     "control.taps: 4 taps cannot match 3 tones: give at least 2 per tone (6)"),
    ({"control__frequency_hz": TONES, "control__taps": 6, "control__path_taps": 4},
     "control.path_taps: 4 taps cannot match 3 tones: give at least 2 per tone (6)"),
    ({"control__frequency_hz": [140, 500], "control__taps": 6},
     "control.frequency_hz[1]: 500 Hz is above the controller's pass band (0.4 x the control rate: 480 Hz)"),
    ({"control__frequency_hz": [140, 140], "control__taps": 6}, "control.frequency_hz: [140.0, 140.0]: the tones "
                                                                 "must differ"),
    ({"control__frequency_hz": TONES, "control__taps": 6, "control__reference": "broadband"},
     "control.frequency_hz: a list of tones needs control.reference: tonal"),
    ({"control__frequency_hz": [20, 280], "control__taps": 6},
     "scene.band_hz: [40, 600] Hz must contain the control frequency 20 Hz (calibration measures in it)"),
])
def test_a_list_of_tones_is_checked(make_rig, tmp_path, changes, message):
    with pytest.raises(RigError) as exc:
        make_rig(**changes)
    assert str(exc.value) == f"{tmp_path / 'sphere-test.yaml'}: {message}"


def test_the_list_is_kept_and_one_tone_stays_one(make_rig):
    r = make_rig(control__frequency_hz=TONES, control__taps=6)
    assert r.control.frequencies == tuple(TONES) and r.control.frequency_hz == 140.0
    one = make_rig()
    assert one.control.frequencies == (280.0,) and one.control.tones == ()


def test_the_preconditioner_inverts_h_at_every_tone():
    from anc_audio.control.felms import tonal_preconditioner

    rng = np.random.default_rng(2)
    H = rng.normal(size=(3, 5, 4)) + 1j * rng.normal(size=(3, 5, 4))  # tones x M_o x A
    w = 2 * np.pi * np.array(TONES) / 1200
    P, delay = tonal_preconditioner(H, w, delta=1e-12)
    assert delay == 0 and P.shape == (12, 4, 4) and np.isrealobj(P)
    for t in range(3):
        resp = np.tensordot(np.exp(-1j * w[t] * np.arange(12)), P, axes=(0, 0))
        assert np.allclose(resp, np.linalg.inv(H[t].conj().T @ H[t]), atol=1e-9)
    # one tone: the two-tap filter of old, P_0 + P_1 z^-1
    P1, _ = tonal_preconditioner(H[1], w[1], delta=1e-12)
    assert P1.shape == (2, 4, 4)
    assert np.allclose(P1[0] + P1[1] * np.exp(-1j * w[1]), np.linalg.inv(H[1].conj().T @ H[1]))


def test_paths_are_fitted_at_every_tone():
    from anc_audio.calibration.fit import tonal_fir
    from anc_audio.dsp.fir import response

    f = np.arange(8, 121) * 5.0
    delay_s = 0.004
    rng = np.random.default_rng(0)
    # a path of a delay and some ringing: no 6-tap FIR is it over the band, but at three tones one can be
    h = np.r_[np.zeros(4), rng.normal(size=30) * np.exp(-np.arange(30) / 8)]
    resp = np.exp(-2j * np.pi * f * delay_s)[:, None, None] * response(h, f, 1200)[:, None, None]
    fir = tonal_fir(f, resp, 1200, f0=TONES, taps=6)
    for tone in TONES:
        i = int(np.flatnonzero(f == tone)[0])
        lag = fir.delay[0, 0] + np.arange(6)
        got = np.sum(fir.taps[0, 0] * np.exp(-2j * np.pi * tone * lag / 1200))
        assert abs(got - resp[i, 0, 0]) < 1e-3 * abs(resp[i, 0, 0]), tone


def test_three_tones_on_the_sphere_each_quieter(make_rig, scene_cache, tmp_path):
    """The primary plays the three tones (the controller drives it); each is evaluated on its own and all
    together; the truth at every tone near the optimum of the same calibration."""
    from anc_audio import monitor
    from anc_audio.backends import open_backend
    from anc_audio.calibration import calibrate

    rig = make_rig(control__frequency_hz=TONES, control__taps=12, calibration={"sweep_s": 1.0, "tail_s": 0.3})
    backend = open_backend(rig, cache_dir=scene_cache)
    cal = calibrate(rig, backend, tmp_path / "cal", figures=False, say=lambda line: None)
    res = monitor.run(rig, backend, cal, duration_s=30.0, before_s=4.0, display=False)
    s = res.summary
    assert s["state"] == "adapting" and [t["frequency_hz"] for t in s["tones"]] == TONES
    for t in s["tones"]:
        assert t["truth_mean"] >= min(6.0, t["optimum_mean"] - 1.0), t
        assert abs(t["truth_mean"] - t["optimum_mean"]) < 2.0, t
        assert abs(t["measured_mean"] - t["truth_mean"]) < 1.0, t
    red = s["reduction_db"]
    # all together: the energies summed over the tones, mic by mic
    assert min(t["truth_mean"] for t in s["tones"]) - 0.5 <= red["truth_mean"] <= max(
        t["truth_mean"] for t in s["tones"]) + 0.5
    assert "tones" not in red
    # the health compares at every tone: the calibration matches the rig
    h = s["health"]
    assert h["warnings"] == [] and h["inner_mismatch_max_db"] < -20 and h["outer_mismatch_max_db"] < -20, h
    assert list(res.controller.lockin_hz) == TONES
    # the input watch expects each mic's level of all three tones (each 1/3 of the reference's power), not of
    # the first: before control an outer mic reads its floor + DEAD_DB (times present / removed where the body
    # makes it louder: the watch expects the smaller, what stays under control)
    from anc_audio.control.inputs import DEAD_DB
    from anc_audio.control.evaluate import tone_indices

    ctl = res.controller
    n_i, n_o = ctl.counts[:2]
    idx = tone_indices(cal, ctl)
    present, removed = (np.mean(np.abs(cal.primary_per_reference(st, idx)[:, n_i:]) ** 2, axis=0)
                        for st in ("present", "removed"))
    outer = ctl.recorded()[0]
    level = np.mean(outer[int(1.5 * ctl.rate_hz):int(4.0 * ctl.rate_hz)].astype(float) ** 2, axis=0)
    expected = ctl.watch.floor[n_i:n_i + n_o] * 10 ** (DEAD_DB / 10)
    off_db = 10 * np.log10(level / (expected * np.maximum(1.0, present / removed)))
    assert np.all(np.abs(off_db) < 0.1), off_db  # 0.007 dB here; the first tone's levels: 0.07-0.33 dB off
    # and warns when the body is taken away
    from anc_audio.backends.events import Event

    res = monitor.run(rig, open_backend(rig, cache_dir=scene_cache), cal, duration_s=16.0, before_s=4.0,
                      display=False, events=[Event(at_s=10.0, kind="remove_body")])
    w = res.summary["health"]["warnings"]
    assert w and 10.0 <= w[0]["time_s"] <= 11.5, w


@pytest.mark.parametrize("tones", [[180.0, 300.0], [100.0, 150.0, 200.0, 250.0, 300.0, 350.0, 400.0, 450.0]])
def test_several_tones_settle_as_fast_as_one(make_rig, scene_cache, tmp_path, tones):
    """Preconditioned tone by tone, 2 and 8 tones reach their level within 2.5 s of control at the auto step, as one
    tone does (1.3 s here: 280 Hz alone), at their optimum, and 3 x the auto step stays stable. (The filter of old:
    3.3 s and 5.9 s; paper-config3-harmonics 13.9 s.) Six outer mics for three loudspeakers: the estimate has a
    floor to settle at (with as many as loudspeakers it falls for the whole run)."""
    from anc_audio import monitor
    from anc_audio.backends import open_backend
    from anc_audio.calibration import calibrate

    rig = make_rig(control__frequency_hz=tones, control__taps=2 * len(tones), control__path_taps=2 * len(tones),
                   calibration={"sweep_s": 1.0, "tail_s": 0.3}, channels__outer=["5-10"], channels__reference=11,
                   scene__outer={"arc": {"radius": 1.5, "count": 6, "start_deg": -70, "stop_deg": 70}})
    cal = calibrate(rig, open_backend(rig, cache_dir=scene_cache), tmp_path / "cal", figures=False,
                    say=lambda line: None)
    auto = None
    for times in (1, 3):
        step = None if auto is None else times * auto
        res = monitor.run(rig, open_backend(rig, cache_dir=scene_cache), cal, duration_s=16.0, before_s=4.0,
                          display=False, step=step)
        s = res.summary
        assert s["state"] == "adapting" and not s["diverged"] and s["retries"] == [], (times, s["reason"])
        assert s["converged_after_s"] <= 2.5, (times, s["converged_after_s"])
        for t in s["tones"]:
            assert t["truth_mean"] >= t["optimum_mean"] - 0.5, (times, t)
        auto = s["step"]


def test_the_simulators_primary_glides_phase_continuously(make_rig, scene_cache):
    """A primary the simulator plays (no primary output) glides from 280 to 300 Hz over 1 s: its drive's
    instantaneous frequency follows the line, and the phase never jumps."""
    from scipy.signal import hilbert

    from anc_audio.backends.simulator import Simulator

    rig = make_rig(channels__primary=None)
    sim = Simulator(rig, noise=False, cache_dir=scene_cache, max_frames=48000)
    rate = rig.device.samplerate_hz
    first = sim._primary_drive(24000)
    sim.samples += 24000
    sim.set_primary("tone", 300.0, over_s=1.0)
    rest = np.concatenate([sim._primary_drive(48000), np.zeros(0)])
    sim.samples += 48000
    after = sim._primary_drive(24000)
    x = np.concatenate([first, rest, after])
    phase = np.unwrap(np.angle(hilbert(x)))
    f = np.diff(phase) * rate / (2 * np.pi)
    t = np.arange(len(f)) / rate
    mid = (t > 0.05) & (t < 0.45)
    assert np.allclose(np.median(f[mid]), 280.0, atol=0.05)
    glide = (t > 0.6) & (t < 1.4)
    want = 280.0 + 20.0 * (t[glide] - 0.5)
    assert np.max(np.abs(np.convolve(f[glide] - want, np.ones(480) / 480, "valid"))) < 0.2
    end = (t > 1.55) & (t < 1.95)
    assert np.allclose(np.median(f[end]), 300.0, atol=0.05)
    assert np.max(np.abs(np.diff(x))) < 2 * np.pi * 300 / rate * np.max(np.abs(x)) * 1.01  # no jump


def test_a_primary_frequency_event_is_checked(make_rig, tmp_path):
    import yaml

    from anc_audio.backends import events

    rig = make_rig(channels__primary=None)
    path = tmp_path / "ev.yaml"
    path.write_text(yaml.safe_dump([{"at_s": 10, "event": "primary_frequency", "hz": 290, "over_s": 60}]))
    (e,) = events.load(path, rig)
    assert (e.kind, e.hz, e.over_s) == ("primary_frequency", 290.0, 60.0)
    assert e.summary() == {"at_s": 10.0, "event": "primary_frequency", "hz": 290.0, "over_s": 60.0}
    driven = make_rig()  # the primary on output 4: anc-audio's tone
    with pytest.raises(RigError) as exc:
        events.load(path, driven)
    assert str(exc.value) == (f"{path}: [0].event: the primary is played by anc-audio on output 4: its tone is the "
                              "controller's (primary_frequency is for a primary the simulator plays)")
    path.write_text(yaml.safe_dump([{"at_s": 10, "event": "primary_frequency", "hz": 900}]))
    with pytest.raises(RigError) as exc:
        events.load(path, rig)
    assert str(exc.value) == f"{path}: [0].hz: 900 Hz must be at most 600 Hz"
    assert events.parse_command("frequency 290 5", rig).summary() == {
        "at_s": 0.0, "event": "primary_frequency", "hz": 290.0, "over_s": 5.0}
