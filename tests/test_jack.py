"""The real PortAudio callback path on a JACK dummy server, with the simulator as a JACK client."""

import subprocess
import sys

import numpy as np
import pytest

from anc_audio.backends import playrec
from anc_audio.backends.simulator import Simulator
from anc_audio.backends.soundcard import SoundcardBackend
from anc_audio.cli import load_rig

pytestmark = pytest.mark.jack


@pytest.fixture
def sim_jack(jack_server):
    """`anc-audio sim-jack paper-config3 --no-noise` in its own process, as a user runs it."""
    proc = subprocess.Popen([sys.executable, "-m", "anc_audio", "sim-jack", "paper-config3", "--no-noise",
                             "--name", "anc-sim-test"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    line = proc.stdout.readline()
    if "ready" not in line:
        proc.kill()
        pytest.fail(f"sim-jack did not start: {line}{proc.stdout.read()}")
    yield "anc-sim-test"
    proc.terminate()
    proc.wait(10)


def test_twenty_seconds_through_sounddevice_match_the_loopback_simulator(sim_jack):
    rig = load_rig("paper-config3")
    backend = SoundcardBackend(rig, device=sim_jack)
    assert (backend.inputs, backend.outputs) == (35, 15)
    rng = np.random.default_rng(0)
    drive = (0.05 * rng.standard_normal((20 * 48000, 15))).astype(np.float32)
    take = playrec(backend, drive, extra_frames=4096)
    assert take.xruns == 0 and not take.status, str(take.status)
    # the same drive through the loopback simulator, offline
    sim = Simulator(rig, noise=False, max_frames=48000)
    full = np.concatenate([drive, np.zeros((4096, 15), np.float32)])
    ref = np.concatenate([sim.process(full[i:i + 48000]).copy() for i in range(0, len(full), 48000)])
    # JACK's graph adds whole periods of latency: align on them
    errors = {lag: np.abs(take.recording[lag:] - ref[:len(ref) - lag]).max() for lag in range(0, 2049, 256)}
    lag = min(errors, key=errors.get)
    assert errors[lag] < 1e-4, errors
    assert np.abs(ref).max() > 0.01  # the mics heard something
