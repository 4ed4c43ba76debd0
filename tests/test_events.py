"""Scripted changes to a simulated rig during a run (`run --events`), and sim-jack's commands."""

import json

import numpy as np
import pytest
import yaml

from anc_audio import cli, monitor
from anc_audio.backends import events as ev
from anc_audio.errors import RigError

FAST = {"calibration__sweep_s": 1.0, "calibration__tail_s": 0.3}
SCRIPT = [{"at_s": 3.0, "event": "dead_mic", "channel": 2},
          {"at_s": 4.0, "event": "remove_body"},
          {"at_s": 5.0, "event": "insert_body", "offset_m": [0.05, 0, 0]},
          {"at_s": 5.5, "event": "insert_body"},  # back in place: a moved body and a warmer air don't mix yet
          {"at_s": 6.0, "event": "temperature", "celsius": 30},
          {"at_s": 6.5, "event": "xrun"},
          {"at_s": 7.0, "event": "clear_faults"},
          {"at_s": 3.5, "event": "clipping", "gain_db": 12}]


def test_each_event_lands_on_the_first_sample_of_its_block(calibrated, tmp_path):
    """However fast the simulation runs, a change at t applies from the block that starts at t (or
    next after it): the simulated stream waits at that boundary while the main thread applies it."""
    rig, backend, cal = calibrated
    path = tmp_path / "events.yaml"
    path.write_text(yaml.safe_dump(SCRIPT))
    events = ev.load(path, rig)
    assert [e.at_s for e in events] == sorted(e["at_s"] for e in SCRIPT)
    sim = backend.simulator
    real, seen = sim.process, []

    def watch(dac):  # the simulator's state for each block it simulates, and that block's first sample
        seen.append((sim.samples, sim.body_present, sim.temperature_c, tuple(sim.body_offset_m),
                     float(sim.mic_scale[1])))
        return real(dac)

    sim.process = watch
    inputs = []
    res = monitor.run(rig, backend, cal, duration_s=9.0, before_s=2.0, display=False, events=events,
                      on_block=lambda ctl, indata: inputs.append(indata[:, 1].copy()))
    B, fs = rig.device.blocksize, rig.device.samplerate_hz
    n0 = seen[0][0]  # the simulator counts the calibration's samples too
    seen = [(n - n0, *state) for n, *state in seen]

    def first(pred):
        return next(s for s, *state in seen if pred(*state))

    due = {e["event"]: int(np.ceil(e["at_s"] * fs / B)) * B for e in SCRIPT[::-1]}  # the first of each kind
    assert first(lambda present, *_: not present) == due["remove_body"]
    assert first(lambda present, t, off, *_: present and off[0] == 0.05) == due["insert_body"]
    back = int(np.ceil(5.5 * fs / B)) * B
    assert all(off[0] == 0.05 for n, _, _, off, _ in seen if due["insert_body"] <= n < back)
    assert all(off == (0.0, 0.0, 0.0) for n, _, _, off, _ in seen if n >= back)
    assert first(lambda present, t, *_: t == 30.0) == due["temperature"]
    # input 2 (inner mic 2) reads a flat zero from the block simulated at 3 s until the faults clear at 7 s
    silent = [b for b, x in enumerate(inputs) if b * B > fs and np.all(x == 0)]  # (block 0 reads zeros)
    assert silent[0] * B == due["dead_mic"] + B  # the recording of a block reaches the next callback
    assert silent[-1] * B == due["clear_faults"]
    assert res.summary["xruns"] == 1
    s = res.summary["events"]
    assert [e["event"] for e in s] == [e.kind for e in events]
    assert [e["applied_at_s"] for e in s] == pytest.approx([np.ceil(e["at_s"] * fs / B) * B / fs for e in s])
    assert s[0] == {"at_s": 3.0, "event": "dead_mic", "channel": 2,
                    "applied_at_s": pytest.approx(due["dead_mic"] / fs)}
    json.dumps(res.summary)  # plain data


@pytest.mark.parametrize("item, message", [
    ({"at_s": 1, "event": "dead_mike", "channel": 2},
     "[0].event: 'dead_mike' is not one of: dead_mic, stuck_mic, clipping"),
    ({"at_s": 1, "event": "dead_mic"}, "[0].channel: missing: event dead_mic needs channel"),
    ({"at_s": 1, "event": "dead_mic", "channel": 9}, "[0].channel: input 9 is not a mic or the reference of "
                                                     "the rig (inputs 1-8)"),
    ({"at_s": 1, "event": "remove_body", "channel": 2}, "[0].channel: event remove_body takes no channel (it takes: "
                                                        "nothing)"),
    ({"at_s": -1, "event": "xrun"}, "[0].at_s: -1 s must be at least 0 s"),
    ({"at_s": 1, "event": "temperature", "celsius": "hot"}, "[0].celsius: expected a number in degC, got str 'hot'"),
    ({"at_s": 1, "event": "xrun", "chanel": 2}, "[0].chanel: unknown key 'chanel' (did you mean 'channel'?)"),
])
def test_an_events_file_is_checked_with_one_line_naming_the_item(make_rig, tmp_path, item, message):
    rig = make_rig()
    path = tmp_path / "e.yaml"
    path.write_text(yaml.safe_dump([item]))
    with pytest.raises(RigError) as info:
        ev.load(path, rig)
    assert str(info.value).startswith(f"{path}: {message}"), str(info.value)


def test_an_events_file_must_be_a_list(make_rig, tmp_path):
    path = tmp_path / "e.yaml"
    path.write_text("at_s: 3\nevent: xrun\n")
    with pytest.raises(RigError, match=r"e.yaml: expected a list of events such as \[\{at_s: 35"):
        ev.load(path, make_rig())


def test_run_refuses_a_bad_events_file_before_anything(make_rig, tmp_path, monkeypatch):
    rig = make_rig()
    monkeypatch.setattr(cli, "load_rig", lambda name: rig)
    (tmp_path / "e.yaml").write_text("- {at_s: 1, event: melt}\n")
    with pytest.raises(SystemExit) as code:
        cli.main(["run", "sphere-test", "--events", str(tmp_path / "e.yaml"), "--calibration", str(tmp_path / "none")])
    assert code.value.code == 1  # the events, not the missing calibration, are what it says


def test_sim_jack_commands_are_the_same_events(make_rig):
    rig = make_rig()
    assert ev.parse_command("insert 0.1 0 0", rig) == ev.Event(0.0, "insert_body", offset_m=(0.1, 0.0, 0.0))
    assert ev.parse_command("fault clipping", rig) == ev.Event(0.0, "clipping")
    assert ev.parse_command("temperature 25", rig).celsius == 25.0
    assert ev.parse_command("  ", rig) is None
    with pytest.raises(RigError, match="input 9 is not a mic or the reference of the rig"):
        ev.parse_command("fault dead_mic 9", rig)
    with pytest.raises(RigError, match="unknown command 'melt'"):
        ev.parse_command("melt", rig)


def test_a_primary_the_simulator_plays_is_switched_off_and_on(make_rig, scene_cache):
    """`primary off|on` (sim-jack) and the events primary_off / primary_on: what a calibration without a
    primary output asks of the person in the room; refused where anc-audio plays the primary itself."""
    from anc_audio.backends.simulator import Simulator

    rig = make_rig(channels__primary=None)
    assert ev.parse_command("primary off", rig) == ev.Event(0.0, "primary_off")
    assert ev.parse_command("primary on", rig) == ev.Event(0.0, "primary_on")
    with pytest.raises(RigError, match="expected remove"):
        ev.parse_command("primary loud", rig)
    sim = Simulator(rig, cache_dir=scene_cache, noise=False)
    silence = np.zeros((256, sim.outputs), np.float32)
    level = [float(np.abs(sim.process(silence)[:, :7]).max()) for _ in range(20)][-1]
    ev.apply(sim, ev.parse_command("primary off", rig))
    off = [float(np.abs(sim.process(silence)[:, :7]).max()) for _ in range(20)][-1]
    ev.apply(sim, ev.parse_command("primary on", rig))
    on = [float(np.abs(sim.process(silence)[:, :7]).max()) for _ in range(20)][-1]
    assert level > 0.01 and off == 0.0 and abs(on - level) < 0.05 * level
    with pytest.raises(RigError, match="the primary is played by anc-audio on output 4: its tone is the "
                                       r"controller's \(primary_off is for a primary the simulator plays\)"):
        ev.parse_command("primary off", make_rig())
