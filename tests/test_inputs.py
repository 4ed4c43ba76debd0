"""Input faults named by channel and role, with their onset in audio time; adaptation held while an input
that the FELMS reads is faulty (issue: the calibration's health during run)."""

import json

import numpy as np
import pytest
import yaml

from anc_audio import bench, cli, monitor
from anc_audio.control import kernels
from anc_audio.control.controller import CLIP_GAP_S, FLAT_S, LOW_S, XRUN_FREEZE_S, Controller
from anc_audio.control.inputs import InputWatch, fault_lines

FS, B = 48000, 256


class Blocks:
    """Feeds a controller blocks of noise on every input (inner 1-3, outer 4-5, reference 6), with per-channel
    changes from a given frame on; polls an InputWatch every block (as if the main thread ran that often)."""

    def __init__(self):
        self.rig = bench.synthetic_rig("watch", 3, 2, 2, 4, blocksize=B)
        self.ctl = Controller(self.rig, bench.synthetic_paths(self.rig), B, record_s=10.0, step=1e-9)
        self.watch = InputWatch(self.ctl)
        self.rng = np.random.default_rng(3)
        self.changes = []  # (from frame, channel (1-based), function of the samples and their frames)
        self.frame = 0
        self.out = np.zeros((B, self.rig.device.outputs), np.float32)

    def run(self, seconds):
        for _ in range(int(seconds * FS / B)):
            x = (0.1 * self.rng.standard_normal((B, self.rig.device.inputs))).astype(np.float32)
            t = self.frame + np.arange(B)
            for start, ch, f in self.changes:
                on = t >= start
                x[on, ch - 1] = f(x[on, ch - 1], t[on])
            self.ctl._call(x, self.out, 0)
            self.frame += B
            self.watch.poll()


def test_dead_stuck_clipping_and_weak_inputs_are_named_with_their_onset():
    b = Blocks()
    b.run(0.5)
    b.ctl.start_control()
    b.ctl.fs[kernels.GAIN], b.ctl.fs[kernels.MODE] = 1.0, kernels.ADAPTING
    b.run(0.1)
    assert b.watch.faults == [] and b.ctl.mode == "adapting"
    dead, stuck, clip, weak = (b.frame + n for n in (100, 2000, 4001, 8000))  # device frames, mid-block
    b.ctl.watch.floor[:] = 1e-4  # the expected level known (noise of 0.1 RMS: 1e-2), 30 dB down
    b.changes += [(dead, 2, lambda v, t: 0 * v), (stuck, 4, lambda v, t: 0 * v + 0.3),
                  (weak, 5, lambda v, t: 1e-3 * v), (clip, 6, lambda v, t: np.where(t == clip, 1.0, v))]
    b.run(0.8)
    got = {(f["role"], f["channel"]): f for f in b.watch.faults}
    assert set(got) == {("inner", 2), ("outer", 4), ("reference", 6), ("outer", 5)}
    assert [got[k]["kind"] for k in (("inner", 2), ("outer", 4), ("reference", 6), ("outer", 5))] == \
        ["dead", "stuck", "clipping", "dead"]
    assert got[("reference", 6)]["time_s"] == pytest.approx(clip / FS, abs=1e-3)  # the clipped sample itself
    for key, start in ((("inner", 2), dead), (("outer", 4), stuck)):
        assert abs(got[key]["time_s"] - start / FS) <= B / FS + 1e-3  # within a block of the onset
    # a level is read from the decimated samples: a block or two later (the decimation filter's length)
    assert 0 <= got[("outer", 5)]["time_s"] - weak / FS <= 0.02
    assert got[("reference", 6)]["until_s"] == pytest.approx(clip / FS, abs=1e-3)  # one sample: ended there
    # ... each named as soon as its evidence is complete: flat FLAT_S, below the floor LOW_S, a clipped sample
    assert FLAT_S <= 0.1 and LOW_S <= 0.2
    assert b.ctl.mode == "frozen" and b.ctl.reason == "adaptation held: inner 2 is flat (dead or stuck)"
    log = b.ctl.log[:b.ctl.block]
    assert log[-1, kernels.LOG_FAULTS] == 3 and log[0, kernels.LOG_FAULTS] == 0  # the clipping is over
    assert b.watch.active() == ["inner 2 dead", "outer 4 stuck", "outer 5 dead"]
    # every input healthy again: the faults end where they did, adaptation resumes after the hold
    healed = b.frame
    b.changes = []
    b.run(XRUN_FREEZE_S + CLIP_GAP_S + 0.1)
    assert all(f["until_s"] is not None for f in b.watch.faults)
    for key in (("inner", 2), ("outer", 4), ("outer", 5)):  # (a dead mic's level is back a block or two later)
        assert 0 <= got[key]["until_s"] - healed / FS <= 0.02
    assert b.ctl.mode == "adapting" and b.watch.active() == []


def test_a_clipping_inner_mic_holds_adaptation_and_the_watchdog_waits():
    """An estimate from clipped samples rises far above its level before control: that is not divergence
    (W does not move while adaptation is held), and the level before control is not polluted by it."""
    b = Blocks()
    b.run(0.5)
    b.ctl.start_control()
    b.ctl.fs[kernels.GAIN], b.ctl.fs[kernels.MODE] = 1.0, kernels.ADAPTING
    baseline = b.ctl.fs[kernels.BASELINE]
    level = b.ctl.fs[kernels.LEVEL]
    W = b.ctl.W.copy()
    b.changes.append((b.frame, 1, lambda v, t: np.clip(1000 * v, -1, 1)))
    b.run(1.0)
    assert b.ctl.mode == "frozen" and b.ctl.reason == "adaptation held: inner 1 clips"
    assert np.array_equal(b.ctl.W, W) and b.ctl.fs[kernels.LEVEL] == level
    assert b.ctl.fs[kernels.BASELINE] == baseline and not b.ctl.diverged
    assert [(f["role"], f["channel"], f["kind"], f["until_s"]) for f in b.watch.faults] == \
        [("inner", 1, "clipping", None)]


def test_fault_lines_group_inputs_of_one_kind_and_time():
    faults = [{"time_s": 35.0, "channel": c, "role": "inner" if c < 19 else "outer", "kind": "clipping",
               "until_s": None} for c in range(1, 35)]
    faults.append({"time_s": 12.0, "channel": 40, "role": "reference", "kind": "dead", "until_s": 13.5})
    assert fault_lines(faults) == ["reference dead from 12.00 s until 13.50 s",
                                   "inner 1-18, outer 19-34 clipping from 35.00 s to the end"]


def _events(tmp_path, rig, items):
    from anc_audio.backends import events as ev

    path = tmp_path / "events.yaml"
    path.write_text(yaml.safe_dump(items))
    return ev.load(path, rig)


def test_every_mic_clipping_never_makes_it_louder_than_no_control(calibrated, tmp_path):
    """The issue's case: +30 dB on every mic's preamp during a run. Adaptation holds from the first clipped
    block, so the truth stays what control had reached; both reductions computed from clipped readings are
    marked unreliable."""
    rig, backend, cal = calibrated
    res = monitor.run(rig, backend, cal, duration_s=14.0, before_s=2.0, display=False,
                      events=_events(tmp_path, rig, [{"at_s": 8.0, "event": "clipping", "gain_db": 30}]))
    s, red = res.summary, res.summary["reduction_db"]
    assert red["truth_mean"] > 5.0 and res.exit_code == 0
    assert s["state"] == "frozen" and s["reason"].startswith("adaptation held: inner ")
    kinds = {(f["role"], f["channel"]): (f["kind"], f["time_s"]) for f in s["faults"]}
    assert set(kinds) == {("inner", c) for c in range(1, 5)} | {("outer", c) for c in range(5, 8)}
    assert all(k == "clipping" and 8.0 <= t < 8.0 + B / FS + 1e-3 for k, t in kinds.values())
    assert red["measured_reliable"] is False
    assert red["measured_unreliable_because"].startswith("outer 5-7 clipping from 8.0")
    assert red["estimated_reliable"] is False


def test_a_dead_reference_and_a_dead_outer_mic_are_named_in_the_json(make_rig, scene_cache, tmp_path,
                                                                      monkeypatch, capsys):
    """A rig whose primary anc-audio does not drive reads its reference input (channel 8): its death and an
    outer mic's (only its preamp's hiss left) are named, in the JSON, the printout and the log."""
    from anc_audio.backends import open_backend
    from anc_audio.calibration import calibrate

    rig = make_rig(calibration__sweep_s=1.0, calibration__tail_s=0.3, channels__primary=None)
    backend = open_backend(rig, cache_dir=scene_cache)
    calibrate(rig, backend, tmp_path / "cal", figures=False, say=lambda line: None)
    monkeypatch.setattr(cli, "load_rig", lambda name: rig)
    monkeypatch.setattr(cli, "_backend", lambda args, r, **kw: backend)
    path = tmp_path / "events.yaml"  # (times on block boundaries: 5.33 ms)
    path.write_text(yaml.safe_dump([{"at_s": 9.6, "event": "dead_mic", "channel": 6, "noise_dbfs": -100},
                                    {"at_s": 10.0, "event": "dead_mic", "channel": 8}]))
    code = cli.main(["run", "sphere-test", "--calibration", str(tmp_path / "cal"), "--fast", "--duration", "13",
                     "--before", "2", "--no-display", "--events", str(path), "--json", str(tmp_path / "r.json"),
                     "--out", str(tmp_path / "runs")])
    out = capsys.readouterr().out
    assert code == 0
    faults = json.loads((tmp_path / "r.json").read_text())["faults"]
    assert [(f["role"], f["channel"], f["kind"]) for f in faults] == [("outer", 6, "dead"), ("reference", 8, "dead")]
    assert 0 <= faults[0]["time_s"] - 9.6 <= 0.02 and 0 <= faults[1]["time_s"] - 10.0 <= 0.02  # (the loopback's
    at = [f"{f['time_s']:.2f}" for f in faults]  # block of latency, the decimation filter's length)
    assert f"fault: outer 6 dead from {at[0]} s to the end" in out and f"fault: reference dead from {at[1]} s" in out
    assert f"the measured reduction is unreliable: outer 6 dead from {at[0]} s" in out
    log = np.genfromtxt(next((tmp_path / "runs").glob("*/log.csv")), delimiter=",", names=True)
    assert log["faults"][log["time_s"] < 9.5].max() == 0 and log["faults"][-1] == 2
