"""The controller: convergence to the optimum, safety (divergence, NaN, stop), no compilation once running."""

import numpy as np
import pytest

from anc_audio import monitor
from anc_audio.backends import open_backend
from anc_audio.calibration import calibrate
from anc_audio.cli import load_rig, main
from anc_audio.control import kernels
from anc_audio.control.controller import compose, paths
from anc_audio.control.evaluate import lock_in, reduction_db
from anc_audio.control.felms import Felms
from anc_audio.control.optimum import optimal_control
from anc_audio.dsp import kernels as dsp_kernels

FAST = {"calibration__sweep_s": 1.0, "calibration__tail_s": 0.3}


@pytest.mark.parametrize("update", [1, 32])
def test_felms_settles_at_the_frequency_domain_optimum(update):
    """A synthetic plant in the estimator's own structure: p = p_primary + H_p * u, e = G * p + H_i * u;
    W changing every sample, or once per 32 samples with the summed gradient (the blocked form)."""
    rng = np.random.default_rng(3)
    N_i, M_o, A, K = 4, 5, 3, 4
    fc, f0 = 1200.0, 280.0
    G = rng.standard_normal((3, M_o, N_i)) * 0.4
    H_p = np.zeros((6, N_i, A))
    H_p[2:] = rng.standard_normal((4, N_i, A)) * 0.3  # two samples of delay
    H_i = np.zeros((8, M_o, A))
    H_i[3:] = rng.standard_normal((5, M_o, A)) * 0.3
    H = compose(G, H_p, H_i)
    n = 60000
    w = 2 * np.pi * f0 / fc
    x = np.sin(w * np.arange(n))[:, None]
    phase = rng.uniform(0, 2 * np.pi, N_i)
    p_primary = np.sin(w * np.arange(n)[:, None] + phase)
    u, e = np.zeros((n, A)), np.zeros((n, M_o))
    Hf = np.tensordot(np.exp(-1j * w * np.arange(H.shape[0])), H, axes=(0, 0))
    alpha = 0.02 / (np.linalg.svd(Hf, compute_uv=False)[0] ** 2 * K * 0.5)
    fe = Felms(G, H_i, H, K, update=update, max_rows=1)
    for i in range(n):
        p = p_primary[i] + sum(H_p[j] @ u[i - j] for j in range(1, H_p.shape[0]) if i - j >= 0)
        u[i:i + 1], e[i:i + 1] = fe.run(p[None], x[i:i + 1], alpha / update, 1.0)
    # the optimum at f0: the primary's estimate E_p = G(f0) P, and the path H(f0)
    Gf = np.tensordot(np.exp(-1j * w * np.arange(G.shape[0])), G, axes=(0, 0))
    E_p = Gf @ lock_in(p_primary, f0, fc, start=0, stop=12000)
    best = np.linalg.norm(E_p + Hf @ optimal_control(Hf, E_p))
    reached = np.linalg.norm(lock_in(e, f0, fc, start=n - 12000, stop=n))
    assert abs(20 * np.log10(reached / best)) < 0.5
    assert reduction_db(E_p, reached)[1] > 3.0  # and that is a real reduction


def watch_outputs(backend):
    """Record the peak of every block the loudspeakers get (and whether it was finite)."""
    sim = backend.simulator
    real = sim.process
    peaks = []

    def process(dac):
        peaks.append(float(np.max(np.abs(dac[:, sim.actuator_columns]))) if np.all(np.isfinite(dac)) else np.nan)
        return real(dac)

    sim.process = process
    return peaks


def test_a_step_100_times_too_large_is_caught_and_faded(calibrated):
    rig, backend, cal = calibrated
    peaks = watch_outputs(backend)
    ctl0 = monitor.Controller(rig, paths(cal), backend.blocksize)
    res = monitor.run(rig, backend, cal, duration_s=12.0, before_s=2.0, step=100 * ctl0.alpha, display=False)
    assert res.exit_code == monitor.EXIT_DIVERGED and res.summary["diverged"]
    assert "estimated error rose" in res.summary["reason"] or "norm" in res.summary["reason"]
    assert np.nanmax(peaks) <= rig.safety.output_limit
    log = res.controller.log[:res.controller.block]
    first = int(np.flatnonzero(log[:, kernels.LOG_MODE] == kernels.DIVERGED)[0])
    after = int(np.ceil(0.06 / res.controller.block_s))  # 50 ms fade plus the interpolation filter
    assert np.all(log[first + after:, kernels.LOG_PEAK] == 0.0)
    assert np.all(res.controller.W == 0.0)  # reset
    assert res.summary["retries"] == []  # a step the user gave is the user's: no retry


def test_a_preconditioned_felms_that_diverges_ramps_in_again_leaving_more_weak_modes_alone(tmp_path):
    """Random sphere 11 (34 inner mics, 18 loudspeakers, 20 outer, 270 Hz): the preconditioner keeping the
    modes of H down to 1e-4 of the strongest diverges (modes at 2-3 % of the strongest that the calibration
    got wrong); the watchdog cuts it, and once the error is back at its level before control the controller
    ramps in again with delta 1e-3: converged, as quiet as a run started with it (24.4 dB measured here),
    the loudspeakers within their limit throughout."""
    import yaml

    from anc_audio import rig as rigs
    from anc_audio.arrangements import random_rig

    path = tmp_path / "random-sphere-11.yaml"
    path.write_text(yaml.safe_dump(random_rig(11, shape="sphere")))
    rig = rigs.load(path)
    backend = open_backend(rig)
    cal = calibrate(rig, backend, tmp_path / "cal", figures=False, say=lambda line: None)
    peaks = watch_outputs(backend)
    res = monitor.run(rig, backend, cal, duration_s=30.0, before_s=5.0, display=False)
    s = res.summary
    assert [(r["reason"], r["delta_relative"]) for r in s["retries"]] == [
        ("estimated error rose far above its level before control", 1e-3)]
    assert res.exit_code == monitor.EXIT_OK and s["state"] == "adapting"
    assert s["reduction_db"]["truth_mean"] > 20.0
    assert np.nanmax(peaks) <= rig.safety.output_limit


def test_a_nan_in_the_inputs_is_caught_and_the_output_silenced(calibrated):
    rig, backend, cal = calibrated
    peaks = watch_outputs(backend)
    blocks = {"n": 0}

    def poison(ctl, indata):
        blocks["n"] += 1
        if blocks["n"] == int(6.0 / ctl.block_s):
            indata[0, 0] = np.nan

    res = monitor.run(rig, backend, cal, duration_s=12.0, before_s=2.0, display=False, on_block=poison)
    assert res.exit_code == monitor.EXIT_DIVERGED and res.summary["reason"] == "NaN or Inf in the signals or " \
                                                                              "the filters"
    assert not np.any(np.isnan(peaks)) and max(peaks) <= rig.safety.output_limit
    assert peaks[-1] == 0.0


def test_stop_fades_out_within_50_ms(calibrated):
    rig, backend, cal = calibrated

    def stop_at_8s(ctl, indata):
        if ctl.block == int(8.0 / ctl.block_s):
            ctl.stop()

    res = monitor.run(rig, backend, cal, duration_s=12.0, before_s=2.0, display=False, on_block=stop_at_8s)
    log = res.controller.log[:res.controller.block]
    stop = int(8.0 / res.controller.block_s)
    assert log[stop - 2, kernels.LOG_PEAK] > 0
    assert np.all(log[stop + int(np.ceil(0.06 / res.controller.block_s)):, kernels.LOG_PEAK] == 0.0)
    assert res.summary["state"] == "stopped"


def test_no_compilation_once_the_stream_runs(calibrated):
    rig, backend, cal = calibrated
    funcs = (kernels.process_block, kernels.felms, dsp_kernels.decimate, dsp_kernels.interpolate)
    ctl = monitor.Controller(rig, paths(cal), backend.blocksize)  # compiles and warms up
    before = [len(f.signatures) for f in funcs]
    res = monitor.run(rig, backend, cal, duration_s=9.0, before_s=2.0, display=False)
    assert [len(f.signatures) for f in funcs] == before == [2, 2, 1, 1]  # float64 and float32
    assert res.exit_code == 0 and ctl.block == 0


def test_an_xrun_freezes_adaptation_and_the_run_goes_on(calibrated):
    rig, backend, cal = calibrated

    def xrun_at_7s(ctl, indata):
        if ctl.block == int(7.0 / ctl.block_s):
            backend.simulator.inject_fault("xrun")

    states = []
    res = monitor.run(rig, backend, cal, duration_s=14.0, before_s=2.0, display=False,
                      on_block=lambda ctl, indata: (xrun_at_7s(ctl, indata), states.append((ctl.mode, ctl.reason))))
    assert res.summary["xruns"] == 1 and res.exit_code == 0
    assert res.summary["reduction_db"]["measured_mean"] > 3.0
    # the state reads "frozen" for the 0.1 s after the xrun, in the log and live, then adapting again
    ctl = res.controller
    mode = ctl.log[:ctl.block, monitor.LOG_FIELDS.index("mode")]
    frozen = np.flatnonzero(mode == kernels.FROZEN)
    lost = int(np.flatnonzero(ctl.log[:ctl.block, monitor.LOG_FIELDS.index("xrun")])[0])
    assert frozen[0] == lost and np.all(np.diff(frozen) == 1)
    assert abs(len(frozen) * ctl.block_s - 0.1) <= ctl.block_s
    assert np.all(mode[frozen[-1] + 1:] == kernels.ADAPTING) and res.summary["state"] == "adapting"
    assert ("frozen", "adaptation held 0.1 s after an xrun") in states


def test_run_exits_3_when_it_diverges(calibrated, tmp_path, monkeypatch):
    rig, backend, cal = calibrated
    monkeypatch.chdir(tmp_path)
    import anc_audio.cli as cli

    monkeypatch.setattr(cli, "load_rig", lambda name: rig)
    monkeypatch.setattr(cli, "_backend", lambda args, r, **kw: backend)
    code = main(["run", "sphere-test", "--calibration", str(tmp_path / "cal"), "--duration", "10", "--before",
                 "2", "--step", "0.2", "--no-display", "--json", str(tmp_path / "run.json")])
    assert code == monitor.EXIT_DIVERGED
    import json

    s = json.loads((tmp_path / "run.json").read_text())
    for key in ("reduction_db", "per_mic", "converged_after_s", "xruns", "callback", "diverged"):
        assert key in s
    assert set(s["callback"]) == {"mean_ms", "p99_ms", "max_ms", "block_ms"}


@pytest.mark.slow
def test_paper_config3_whole_pipeline(tmp_path):
    rig = load_rig("paper-config3")
    backend = open_backend(rig)
    cal = calibrate(rig, backend, tmp_path / "cal", figures=False)
    res = monitor.run(rig, backend, cal, duration_s=40.0, before_s=5.0, display=False, out_dir=tmp_path / "run")
    red = res.summary["reduction_db"]
    assert res.exit_code == 0 and res.summary["xruns"] == 0
    assert red["measured_mean"] >= 10.0 and red["measured_min"] >= 5.0
    assert abs(red["measured_mean"] - red["optimum_mean"]) <= 2.0
    assert abs(red["truth_mean"] - red["measured_mean"]) <= 1.0
    assert (tmp_path / "run" / "run.png").is_file() and (tmp_path / "run" / "log.csv").is_file()


def test_broadband_reference_spectrum_and_rms():
    """The generated broadband reference: band-limited noise of NOISE_RMS, flat in the band, -40 dB outside."""
    from scipy.signal import welch

    from anc_audio.control.controller import NOISE_RMS, noise_filter

    fc, band = 1200.0, (60.0, 400.0)
    h = noise_filter(band, fc)
    rng = np.array([12345, 0], np.uint64)
    white = np.array([kernels.gaussian(rng) for _ in range(200000)])
    assert abs(white.mean()) < 0.01 and abs(white.std() - 1) < 0.01
    x = np.convolve(white, h)[len(h):-len(h)]
    assert abs(x.std() - NOISE_RMS) < 0.01 * NOISE_RMS
    f, p = welch(x, fs=fc, nperseg=1024)
    inband = (f > band[0] + 15) & (f < band[1] - 15)
    level = 10 * np.log10(p[inband])
    assert level.max() - level.min() < 2.0
    fo = np.r_[np.linspace(0, band[0] - 45, 50), np.linspace(band[1] + 45, fc / 2, 50)]  # beyond the transitions
    H = np.abs(np.exp(-2j * np.pi * np.outer(fo, np.arange(len(h))) / fc) @ h)
    H_in = np.abs(np.exp(-2j * np.pi * np.outer(f[inband], np.arange(len(h))) / fc) @ h)
    assert 20 * np.log10(H.max() / H_in.mean()) < -60


BROADBAND = {"control__reference": "broadband", "control__taps": 32, "control__path_taps": 32,
             "control__band_hz": [60, 450]}


def test_broadband_control_on_the_sphere(make_rig, scene_cache, tmp_path):
    rig = make_rig(**FAST, **BROADBAND)
    backend = open_backend(rig, cache_dir=scene_cache)
    cal = calibrate(rig, backend, tmp_path / "cal", figures=False)
    res = monitor.run(rig, backend, cal, duration_s=30.0, before_s=4.0, display=False)
    red = res.summary["reduction_db"]
    assert res.exit_code == 0 and red["band_hz"] == [60.0, 450.0]
    assert red["measured_mean"] >= 10.0
    assert abs(red["truth_mean"] - red["measured_mean"]) <= 1.0
    assert red["measured_mean"] <= red["optimum_mean"] + 0.5  # the non-causal optimum bounds it
    assert red["causality_margin_ms"] > 0  # the generated drive leaves the primary before the loudspeakers act


def test_tonal_control_measured_against_the_reference_input(make_rig, scene_cache, tmp_path):
    """No primary output: calibration measures the primary against the reference input (H1), and the
    run's measured reduction comes from that incident field; it must read the truth."""
    rig = make_rig(**FAST, channels__primary=None)
    backend = open_backend(rig, cache_dir=scene_cache)
    cal = calibrate(rig, backend, tmp_path / "cal", figures=False)
    res = monitor.run(rig, backend, cal, duration_s=30.0, before_s=4.0, display=False)
    red = res.summary["reduction_db"]
    assert res.exit_code == 0 and red["truth_mean"] >= 10.0
    assert abs(red["truth_mean"] - red["measured_mean"]) <= 1.0  # 7.9 dB apart before the H1 was aligned
    assert red["measured_mean"] <= red["optimum_mean"] + 0.5


def test_broadband_with_a_late_reference_is_reported(make_rig, scene_cache, tmp_path, capsys):
    """The reference input records the drive as the mics record the field: with the loop's latency (block,
    converters, resampling) longer than the primary's 12 ms of flight, broadband control cannot be causal."""
    from anc_audio.report import print_run

    rig = make_rig(**FAST, **BROADBAND, channels__primary=None)
    backend = open_backend(rig, cache_dir=scene_cache)
    cal = calibrate(rig, backend, tmp_path / "cal", figures=False)
    res = monitor.run(rig, backend, cal, duration_s=16.0, before_s=4.0, display=False)
    red = res.summary["reduction_db"]
    assert red["causality_margin_ms"] < -10.0
    assert red["estimated_mean"] < 3.0
    print_run(res.summary)
    assert "warning: the reference knows the primary's noise" in capsys.readouterr().out


@pytest.mark.slow
def test_paper_config3_broadband_whole_pipeline(tmp_path):
    """Band-limited noise (40-480 Hz) on the primary, 32-tap paths and filters: the band's scattered power."""
    rig = load_rig("paper-config3-broadband")
    backend = open_backend(rig)
    cal = calibrate(rig, backend, tmp_path / "cal", figures=False)
    res = monitor.run(rig, backend, cal, duration_s=40.0, before_s=5.0, display=False)
    red = res.summary["reduction_db"]
    assert res.exit_code == 0 and res.summary["xruns"] == 0
    assert red["measured_mean"] >= 10.0 and red["measured_min"] >= 5.0
    assert abs(red["truth_mean"] - red["measured_mean"]) <= 1.0
    assert red["optimum_mean"] - 2.0 <= red["measured_mean"] <= red["optimum_mean"] + 0.5
    # the reference's eigenmodes equalised as well as H's: 5.9 s here (15.8 s with H's alone, the band's edges
    # creeping; the plain FELMS 26 s)
    assert res.summary["converged_after_s"] <= 8.0


def test_convergence_of_a_noise_reference_reads_its_level_over_seconds():
    """One block's |e|^2 of band-limited noise wanders by more than the 1 dB tolerance: its convergence is
    read from the level over NOISE_LEVEL_S; a tone's from the block's."""
    from anc_audio.control.evaluate import NOISE_LEVEL_S, converged_after_s

    rng = np.random.default_rng(0)
    block_s = 256 / 48000
    t = np.arange(int(40 / block_s)) * block_s
    level = np.where(t < 5, 1.0, 1e-3 + (1 - 1e-3) * np.exp(-(t - 5) / 0.5))  # within 1 dB 4.1 s after 5 s
    noisy = level * rng.chisquare(8, len(t)) / 8  # one block's estimate: +-3 dB
    assert 4.1 <= converged_after_s(t, noisy, 5.0, NOISE_LEVEL_S) <= 4.1 + NOISE_LEVEL_S
    assert converged_after_s(t, noisy, 5.0, 0.0) > 30.0  # block by block: the whole run
    assert 4.0 <= converged_after_s(t, level, 5.0, 0.0) <= 4.2  # a tone's level is steady block by block
    # a trace whose blocks were merged in pairs, twice (a long run's): the same time, to its rows' spacing
    merged_t, merged_p = t[:len(t) // 4 * 4].reshape(-1, 4).mean(1), level[:len(t) // 4 * 4].reshape(-1, 4).mean(1)
    assert abs(converged_after_s(merged_t, merged_p, 5.0, 0.0) - converged_after_s(t, level, 5.0, 0.0)) <= 4 * block_s


def test_the_live_line_names_the_loudest_loudspeaker_and_says_when_the_limit_clips_it():
    line = monitor.output_peak_line(np.array([0.1, 0.25, 0.05]), [3, 4, 5], 0.5)
    assert line == "loudest loudspeaker 2 (output 4): peak -12.0 dBFS of the limit -6.0 dBFS"
    assert monitor.output_peak_line(np.array([0.1, 0.5]), [1, 2], 0.5).endswith(
        "loudest loudspeaker 2 (output 2): peak -6.0 dBFS of the limit -6.0 dBFS - AT THE LIMIT")
    assert monitor.output_peak_line(np.zeros(3), [1, 2, 3], 1.0) == "loudspeakers silent (the limit 0.0 dBFS)"


def test_a_run_whose_evaluation_window_reaches_past_the_last_recorded_sample_is_evaluated(calibrated):
    """15 s with control from 5 s: the last 10 s were asked of a recording 3 control samples shorter (the
    stream's latency), and the lock-in took the asked length against the samples there were (a ValueError)."""
    rig, backend, cal = calibrated
    res = monitor.run(rig, backend, cal, duration_s=15.0, display=False)
    assert res.exit_code == monitor.EXIT_OK and res.summary["reduction_db"]["truth_mean"] > 10
