"""The calibration's health during a run: the mics' phasors at f0 (a tonal reference) or the mics predicted
over the band (broadband) against what the calibration says from the drives and the reference; a rig that no
longer matches is flagged within seconds, with its likely cause."""

import types

import numpy as np
import pytest
import yaml

from anc_audio import monitor
from anc_audio.backends import events as ev
from anc_audio.backends import open_backend
from anc_audio.calibration import calibrate
from anc_audio.control import kernels
from anc_audio.control.health import MISMATCH_WARN_DB, Health, mismatch_db
from anc_audio.control.watch_kernels import predict, residuals

FAST = {"calibration__sweep_s": 1.0, "calibration__tail_s": 0.3}


@pytest.fixture
def sphere(calibrated_sphere):
    return calibrated_sphere


BROADBAND = {"control__reference": "broadband", "control__taps": 32, "control__path_taps": 32,
             "control__band_hz": [60, 450], "calibration__sweep_s": 1.0, "calibration__tail_s": 0.3}


@pytest.fixture(scope="module")
def broadband_sphere(tmp_path_factory):
    """The sphere test rig with a broadband reference, calibrated once for this module."""
    import copy

    from anc_audio import rig as rigs
    from conftest import SPHERE_RIG

    tmp = tmp_path_factory.mktemp("broadband-sphere")
    d = copy.deepcopy(SPHERE_RIG)
    d["calibration"] = {"sweep_s": 1.0, "tail_s": 0.3}
    d["control"].update(reference="broadband", taps=32, path_taps=32, band_hz=[60, 450])
    rig = rigs.from_dict(d, str(tmp / "sphere-broadband.yaml"))
    cal = calibrate(rig, open_backend(rig, cache_dir=tmp), tmp / "cal", figures=False, say=lambda line: None)
    return rig, cal, tmp


def _run(sphere, items, duration_s=14.0):
    rig, cal, tmp = sphere
    path = tmp / "events.yaml"
    path.write_text(yaml.safe_dump(items))
    backend = open_backend(rig, cache_dir=tmp)
    return monitor.run(rig, backend, cal, duration_s=duration_s, before_s=2.0, display=False,
                       events=ev.load(path, rig))


def test_a_healthy_run_reads_what_its_calibration_predicts(sphere):
    res = _run(sphere, [])
    h = res.summary["health"]
    assert h["warnings"] == []
    assert h["inner_mismatch_max_db"] < -35 and h["outer_mismatch_max_db"] < -35  # the threshold is -20 dB
    assert MISMATCH_WARN_DB == -20.0
    red = res.summary["reduction_db"]
    assert red["measured_reliable"] and abs(red["measured_mean"] - red["truth_mean"]) < 1.0
    # the log carries the comparisons over time
    times = [t for t, *_ in res.health.history]
    assert np.allclose(np.diff(times), 0.5) and times[-1] == pytest.approx(14.0, abs=0.5)


@pytest.mark.parametrize("band_taps", [0, 9])
def test_the_kernel_predicts_the_mics_as_numpy_convolves_the_sources(band_taps):
    """The prediction over a broadband band: every mic the sum of its sources through FIRs after bulk delays
    (np.convolve), its residual against the measured mics and the prediction through the band-pass (none, or
    9 taps), their energies summed in the kernel; blocks of any number of samples (the history moved back when
    full), more mics than a panel of the product's tile, and a source's delays none of them zero."""
    rng = np.random.default_rng(3)
    mics, A, K, N = 37, 3, 5, 1200
    delay = rng.integers(0, 9, (mics, A + 1))
    delay[:, 1] += 4  # a source that reaches every mic late: its lead
    h = rng.standard_normal((mics, A + 1, K))
    band = rng.standard_normal(band_taps)
    rows = 40
    pred = kernels.prediction(delay, h, band, rows, 1)
    src = rng.standard_normal((N, A + 1))  # the drives, then the reference
    y = np.zeros((N, mics))
    for m in range(mics):
        for s in range(A + 1):
            y[:, m] += np.convolve(src[:, s], np.r_[np.zeros(delay[m, s]), h[m, s]])[:N]
    residual = 0.01 * rng.standard_normal((N, mics))
    measured = y + residual
    n = 0
    while n < N:
        k = min(int(rng.integers(1, rows + 1)), N - n)
        predict(pred, k, src[n:n + k, :A], src[n:n + k, A:], A)
        for i in range(k):
            residuals(pred, measured[n + i], i, k)
        n += k
    if band_taps:
        y = np.stack([np.convolve(y[:, m], band)[:N] for m in range(mics)], axis=1)
        residual = np.stack([np.convolve(residual[:, m], band)[:N] for m in range(mics)], axis=1)
    assert np.allclose(pred.sums[:, 0], np.sum(residual ** 2, axis=0), rtol=1e-9)
    assert np.allclose(pred.sums[:, 1], np.sum(y ** 2, axis=0), rtol=1e-9)


def test_a_healthy_broadband_run_reads_what_its_calibration_predicts_over_the_band(broadband_sphere):
    res = _run(broadband_sphere, [])
    h = res.summary["health"]
    assert h["warnings"] == [] and h["windows"] >= 26
    assert h["inner_mismatch_max_db"] < -40 and h["outer_mismatch_max_db"] < -40  # measured -49 and -54 dB
    assert res.summary["reduction_db"]["measured_reliable"]


def test_a_broadband_reference_input_is_compared_over_the_band_only(tmp_path):
    """No primary output: the simulator plays white noise, wider than the control band, and the reference input
    records it; outside the band the FIRs are not fitted, so the comparison is band-passed (without it this
    healthy run warned at 1.0 s, mismatch -7 dB)."""
    import copy

    from anc_audio import rig as rigs
    from conftest import SPHERE_RIG

    d = copy.deepcopy(SPHERE_RIG)
    d["calibration"] = {"sweep_s": 1.0, "tail_s": 0.3}
    d["control"].update(reference="broadband", taps=32, path_taps=32, band_hz=[60, 450])
    d["channels"].pop("primary")
    rig = rigs.from_dict(d, str(tmp_path / "sphere-reference.yaml"))
    cal = calibrate(rig, open_backend(rig, cache_dir=tmp_path), tmp_path / "cal", figures=False,
                    say=lambda line: None)
    res = monitor.run(rig, open_backend(rig, cache_dir=tmp_path), cal, duration_s=16.0, before_s=4.0,
                      display=False)
    h = res.summary["health"]
    assert h["warnings"] == [] and h["inner_mismatch_max_db"] < -40 and h["outer_mismatch_max_db"] < -40  # -52


@pytest.mark.parametrize("items", [
    [{"at_s": 8.0, "event": "remove_body"}],
    [{"at_s": 8.0, "event": "remove_body"}, {"at_s": 8.0, "event": "insert_body", "offset_m": [0.05, 0, 0]}],
    [{"at_s": 8.0, "event": "temperature", "celsius": 30}],
], ids=["removed", "moved 5 cm", "10 degC warmer"])
def test_a_broadband_rig_that_no_longer_matches_is_flagged_within_5_s(broadband_sphere, items):
    res = _run(broadband_sphere, items)
    h = res.summary["health"]
    first = h["warnings"][0]
    assert 8.0 < first["time_s"] <= 8.0 + 5.0 and first["mismatch_db"] > MISMATCH_WARN_DB
    assert first["cause"].startswith("the field at every mic changed")
    assert res.summary["reduction_db"]["measured_reliable"] is False


@pytest.mark.parametrize("items, cause", [
    ([{"at_s": 8.0, "event": "remove_body"}], "the field at every mic changed"),
    ([{"at_s": 8.0, "event": "remove_body"}, {"at_s": 8.0, "event": "insert_body", "offset_m": [0.05, 0, 0]}],
     "the field at every mic changed"),
    ([{"at_s": 8.0, "event": "temperature", "celsius": 30}], "the speed of sound changed (the air warmer)"),
], ids=["removed", "moved 5 cm", "10 degC warmer"])
def test_a_rig_that_no_longer_matches_is_flagged_within_5_s_and_its_measured_reduction_unreliable(sphere, items,
                                                                                                  cause):
    res = _run(sphere, items)
    h = res.summary["health"]
    assert h["warnings"], h
    first = h["warnings"][0]
    assert 8.0 < first["time_s"] <= 8.0 + 5.0 and first["mismatch_db"] > MISMATCH_WARN_DB
    assert cause in first["cause"]
    red = res.summary["reduction_db"]
    assert red["measured_reliable"] is False
    assert red["measured_unreliable_because"].startswith(f"the rig no longer matches its calibration from "
                                                         f"{first['time_s']:.1f} s")


def _health(n_inner, n_outer):
    """A Health of `n_inner` + `n_outer` mics, without a controller (for its pattern of causes)."""
    h = Health.__new__(Health)
    h.ctl = types.SimpleNamespace(input_name=lambda i: f"{'inner' if i < n_inner else 'outer'} {i + 1}")
    return h


def test_the_cause_is_named_from_the_pattern():
    rng = np.random.default_rng(0)
    P = rng.standard_normal(20) + 1j * rng.standard_normal(20)
    h = _health(12, 8)
    mics = np.arange(20)
    # every path faster by the same fraction: every mic at its level, its phase ahead by a similar amount
    warmer = P * np.exp(1j * rng.uniform(0.2, 0.35, 20))
    assert "the speed of sound changed (the air warmer)" in h.cause(np.abs(warmer - P) ** 2, mics, (warmer, P))
    colder = P * np.exp(-1j * rng.uniform(0.2, 0.35, 20))
    assert "the air colder" in h.cause(np.abs(colder - P) ** 2, mics, (colder, P))
    # three mics moved, the others a little off
    moved = P * (1 + 0.01 * rng.standard_normal(20))
    moved[[3, 9, 15]] *= 1.8 * np.exp(1j)
    assert h.cause(np.abs(moved - P) ** 2, mics, (moved, P)) == ("a few mics carry it (inner 4, inner 10, outer 16): "
                                                                 "they, or the body near them, moved")
    # the body removed: every mic's level changes, both ways
    removed = P * rng.uniform(0.3, 2.0, 20)
    assert h.cause(np.abs(removed - P) ** 2, mics, (removed, P)).startswith("the field at every mic changed")
    # of a few mics in all, three are not "a few"
    assert h.cause(np.abs(moved - P)[:6] ** 2, mics[:6], (moved[:6], P[:6])).startswith(
        "the field at every mic changed")
    # over a broadband band (energies only): a few mics, else the field, the temperature among its causes
    assert h.cause(np.abs(moved - P) ** 2, mics).startswith("a few mics carry it (inner 4, inner 10, outer 16)")
    assert "the primary changed, or the air's temperature" in h.cause(np.abs(removed - P) ** 2, mics)
    assert mismatch_db(P * 1.1, P) == pytest.approx(-20.0, abs=1e-9)
