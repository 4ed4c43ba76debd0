"""The real PortAudio callback path on a JACK dummy server, with the simulator as a JACK client."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import JACK_PERIOD, sim_jack_client

from anc_audio.backends import playrec
from anc_audio.backends.simulator import Simulator
from anc_audio.backends.soundcard import SoundcardBackend
from anc_audio.cli import load_rig
from anc_audio.control.slots import LOG_FIELDS

pytestmark = pytest.mark.jack


@pytest.fixture
def sim_jack(jack_server):
    """`anc-audio sim-jack paper-config3 --no-noise` in its own process, as a user runs it."""
    with sim_jack_client("anc-sim-test") as name:
        yield name


def test_takes_through_sounddevice_match_the_loopback_simulator(sim_jack):
    """Sample for sample, what PortAudio records through sim-jack is what the loopback simulator computes.

    JACK's dummy driver keeps its periods with a timer; on a shared virtual machine that timer's thread
    is sometimes woken late by the host (measured here: a SCHED_FIFO thread woken more than 5 ms late 8
    times in 30 s on an idle machine), and JACK then counts an xrun whatever its clients do. So, as
    calibration does, a take with an xrun is taken again: two clean 5 s takes out of eight at most.
    """
    rig = load_rig("paper-config3")
    backend = SoundcardBackend(rig, device=sim_jack)
    assert (backend.inputs, backend.outputs) == (35, 15)
    rng = np.random.default_rng(0)
    drive = (0.05 * rng.standard_normal((5 * 48000, 15))).astype(np.float32)
    # the same drive through the loopback simulator, offline (sim-jack heard silence before each take)
    sim = Simulator(rig, noise=False, max_frames=48000)
    full = np.concatenate([drive, np.zeros((8192, 15), np.float32)])
    ref = np.concatenate([sim.process(full[i:i + 48000]).copy() for i in range(0, len(full), 48000)])
    assert np.abs(ref).max() > 0.01  # the mics heard something
    clean, xruns = 0, []
    for _ in range(8):
        take = playrec(backend, drive, extra_frames=8192)
        xruns.append(take.xruns)
        if take.xruns:
            continue
        # JACK's graph and sim-jack's worker add whole periods of latency: align on them
        errors = {lag: np.abs(take.recording[lag:] - ref[:len(ref) - lag]).max()
                  for lag in range(0, 8 * JACK_PERIOD + 1, 256)}
        lag = min(errors, key=errors.get)
        assert errors[lag] < 1e-4, errors
        clean += 1
        if clean == 2:
            break
    assert clean == 2, xruns


@pytest.mark.parametrize("name, figure, within_db, method", [
    ("paper-config3", "measured_mean", 1.0, "sequential"),
    ("paper-config3-internal", "estimated_mean", 3.0, "interleaved")])
def test_a_run_through_sounddevice_reduces_as_much_as_on_the_loopback(jack_server, tmp_path, name, figure, within_db,
                                                                      method):
    """Calibrate and run paper-config3 through PortAudio on the JACK dummy server, the simulator a JACK
    client in its own process (the body moved by sim-jack's stdin commands when calibrate asks), then
    the same on the loopback backend; and the same rig without any reference (the tone tracked from the
    inner mics: nothing measured, the estimate's reduction compared), calibrated with interleaved sweeps
    (one swept take of about 4.4 s per stage through JACK instead of 14 of 0.9 s)."""
    import os

    import yaml

    from anc_audio import monitor
    from anc_audio import rig as rigs
    from anc_audio.backends import open_backend
    from anc_audio.calibration import calibrate

    data = yaml.safe_load((Path(__file__).resolve().parent.parent / "rigs" / f"{name}.yaml").read_text())
    # real-time takes: keep them short; retaken after an xrun of the dummy driver, as on a busy machine
    data["calibration"] = {"sweep_s": 0.6, "tail_s": 0.3, "retakes": 10, "method": method}
    path = tmp_path / "config3-fast.yaml"
    path.write_text(yaml.safe_dump(data))
    os.symlink(Path(__file__).resolve().parent.parent / "rigs" / "cache", tmp_path / "cache")  # the shipped scene
    rig = rigs.load(path)
    proc = subprocess.Popen([sys.executable, "-m", "anc_audio", "sim-jack", str(path), "--name", "anc-sim-run"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert "ready" in proc.stdout.readline()
        proc.stdout.readline()

        def prompt(message):  # as a person in the room: the body, and a primary anc-audio does not drive
            command = ("remove" if "Remove" in message else "primary off" if "primary source off" in message
                       else "primary on" if "primary source on" in message else "insert")
            proc.stdin.write(command + "\n")
            proc.stdin.flush()
            assert proc.stdout.readline().startswith("ok ")

        backend = SoundcardBackend(rig, device="anc-sim-run")
        cal = calibrate(rig, backend, tmp_path / "cal-jack", prompt=prompt, figures=False)
        prompt("Put the body back")
        jack_run = monitor.run(rig, backend, cal, duration_s=16.0, display=False)
    finally:
        proc.stdin.write("quit\n")
        proc.stdin.flush()
        proc.wait(10)
    last = proc.stdout.read().strip().splitlines()[-1]  # sim-jack's periods, xruns and late periods
    loop = open_backend(rig)
    loop_run = monitor.run(rig, loop, calibrate(rig, loop, tmp_path / "cal-loop", figures=False), duration_s=16.0,
                           display=False)
    # JACK's dummy driver misses a period now and then on this shared virtual machine (see the test
    # above: its timer thread is woken late by the host, whatever the clients do). The controller freezes
    # adaptation for those and must still match the loopback; anc-audio's own callback must be far from late on
    # average and never late at its 99th percentile (the host preempts it too: a CI run on these shared cores read
    # a p99 of 2.76 ms of a 5.33 ms block, where the half-block bound of before was 2.67)
    xrun_blocks = np.flatnonzero(jack_run.controller.log[:jack_run.controller.block, LOG_FIELDS.index("xrun")])
    assert jack_run.summary["xruns"] <= 12 and jack_run.exit_code == 0, xrun_blocks
    cb = jack_run.summary["callback"]
    assert cb["mean_ms"] < 0.25 * cb["block_ms"] and cb["p99_ms"] < cb["block_ms"], cb
    a, b = jack_run.summary["reduction_db"][figure], loop_run.summary["reduction_db"][figure]
    # (the estimate's band power near 48 dB is at its noise floor: 47.9 and 49.5 dB in two JACK runs here)
    assert b >= 10.0 and abs(a - b) <= within_db, (a, b, jack_run.summary["xruns"], last)


def test_the_tests_run_their_own_jack_server(jack_server, sim_jack):
    """Never the default server (on a lab machine it drives the real interface): sim-jack, started by the
    tests, registered its ports on the tests' private server."""
    import os

    import jack

    assert jack_server == "anc-audio-test" and os.environ["JACK_DEFAULT_SERVER"] == jack_server
    client = jack.Client("anc-audio-lsp", no_start_server=True, servername=jack_server)
    try:
        assert len(client.get_ports(f"{sim_jack}:capture_")) == 35
    finally:
        client.close()


def _connected(server, client):
    """True when a port of `client` on the JACK server `server` is connected (jack_lsp -c indents the peers)."""
    out = subprocess.run(["jack_lsp", "-s", server, "-c", client], capture_output=True, text=True, timeout=10)
    return any(line.startswith(" ") for line in out.stdout.splitlines())


def test_a_jack_server_that_dies_during_calibration_ends_it_in_one_line(tmp_path):
    """jackd killed during a take of `calibrate` through the sound-card backend: the device is reported
    within 2 s of silence, the process exits (no hang in PortAudio, no abort at exit), nothing is written."""
    import os
    import signal
    import time

    from conftest import start_jackd

    name = "anc-audio-test-dies"  # fixed: the next run's server reclaims the registry entry this kill leaves
    server = start_jackd(name)
    env = {**os.environ, "JACK_DEFAULT_SERVER": name}
    sim = subprocess.Popen([sys.executable, "-m", "anc_audio", "sim-jack", "paper-config3", "--no-noise", "--name",
                            "anc-sim-dies"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        assert "ready" in sim.stdout.readline()
        cal = subprocess.Popen([sys.executable, "-m", "anc_audio", "calibrate", "paper-config3", "--backend",
                                "soundcard", "--device", "anc-sim-dies", "--yes", "--out", str(tmp_path / "cal")],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        # inside the first take (the calibration runs for minutes), once its stream is connected to sim-jack:
        # killed while PortAudio opens the stream, PortAudio prints its own assertion on stderr; a fixed wait
        # missed on a loaded machine or a cold numba cache. jack_lsp, a process of its own, watches (a JACK
        # client of this process, closed before the kill, crashed a later garbage collection of the session).
        deadline = time.monotonic() + 120.0
        while not _connected(name, "anc-sim-dies"):
            assert cal.poll() is None and time.monotonic() < deadline, cal.communicate()
            time.sleep(0.2)
        time.sleep(1.0)
        server.send_signal(signal.SIGKILL)
        t0 = time.monotonic()
        out, err = cal.communicate(timeout=30)
        took = time.monotonic() - t0
        assert cal.returncode == 1, (out[-500:], err)
        assert err.startswith("anc-audio: error: ") and err.count("\n") == 1, err
        assert "the device stopped answering" in err or "cannot open the stream" in err, err
        assert took < 10.0  # 2 s to notice, at most 3 s for PortAudio to let go
        assert not (tmp_path / "cal").exists()
        assert sim.wait(10) == 1  # sim-jack noticed too, and said so
        assert "the JACK server let 'anc-sim-dies' go" in sim.stdout.read()
    finally:
        for p in (sim, server):
            if p.poll() is None:
                p.kill()
                p.wait()
        from pathlib import Path

        for f in Path("/dev/shm").glob(f"jack*_{name}_*"):  # what the killed server left of its own
            f.unlink(missing_ok=True)


def test_probe_through_jack_names_the_cables_swapped_against_the_rig_file(jack_server, tmp_path):
    """sim-jack runs the rig as it is really wired (loudspeaker cables 1 and 3 swapped); `probe` reads its
    interface through PortAudio with the rig's file and names both outputs, exit status 1."""
    import json

    import yaml

    from conftest import SPHERE_RIG

    rig_file, wired_file = tmp_path / "sphere-test.yaml", tmp_path / "wired" / "sphere-test.yaml"
    wired_file.parent.mkdir()
    rig = dict(SPHERE_RIG, calibration={"retakes": 10})  # retaken after an xrun of the dummy driver
    rig_file.write_text(yaml.safe_dump(rig))
    wired = json.loads(json.dumps(rig))
    wired["channels"]["actuators"] = [3, 2, 1]
    wired_file.write_text(yaml.safe_dump(wired))
    sim = subprocess.Popen([sys.executable, "-m", "anc_audio", "sim-jack", str(wired_file), "--name", "anc-sim-wired"],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert "ready" in sim.stdout.readline()
        out = subprocess.run([sys.executable, "-m", "anc_audio", "probe", str(rig_file), "--backend", "soundcard",
                              "--device", "anc-sim-wired", "--yes", "--json", str(tmp_path / "p.json")],
                             capture_output=True, text=True, timeout=300)
    finally:
        sim.terminate()
        sim.wait(10)
    assert out.returncode == 1, (out.stdout[-2000:], out.stderr)
    assert out.stderr == ("anc-audio: error: probe: 2 wiring mismatch(es) and 0 input fault(s), listed above: fix "
                          "them (or the rig file) before calibrating\n")
    s = json.loads((tmp_path / "p.json").read_text())
    assert [m.split(";")[0] for m in s["mismatches"]] == ["output 1 is heard first at input 3",
                                                         "output 3 is heard first at input 1"]
    assert all("(it sounds like actuator" in m for m in s["mismatches"])
    # JACK's graph adds whole periods to the loopback's round trip, never less than it
    assert s["round_trip_s"] >= 0.003 + JACK_PERIOD / 48000 and s["wiring"][3]["first"] == [8]
