"""The calibration's health during a run: the mics' phasors at f0 against what the calibration predicts from
the drives and the reference; a rig that no longer matches is flagged within seconds, with its likely cause."""

import types

import numpy as np
import pytest
import yaml

from anc_audio import monitor
from anc_audio.backends import events as ev
from anc_audio.backends import open_backend
from anc_audio.control.health import MISMATCH_WARN_DB, Health, mismatch_db

FAST = {"calibration__sweep_s": 1.0, "calibration__tail_s": 0.3}


@pytest.fixture
def sphere(calibrated_sphere):
    return calibrated_sphere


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
    assert "the speed of sound changed (the air warmer)" in h.cause(warmer, P, mics)
    assert "the air colder" in h.cause(P * np.exp(-1j * rng.uniform(0.2, 0.35, 20)), P, mics)
    # three mics moved, the others a little off
    moved = P * (1 + 0.01 * rng.standard_normal(20))
    moved[[3, 9, 15]] *= 1.8 * np.exp(1j)
    assert h.cause(moved, P, mics) == "a few mics carry it (inner 4, inner 10, outer 16): they, or the body near " \
                                      "them, moved"
    # the body removed: every mic's level changes, both ways
    assert h.cause(P * rng.uniform(0.3, 2.0, 20), P, mics).startswith("the field at every mic changed")
    # of a few mics in all, three are not "a few"
    assert h.cause(moved[:6], P[:6], mics[:6]).startswith("the field at every mic changed")
    assert mismatch_db(P * 1.1, P) == pytest.approx(-20.0, abs=1e-9)
