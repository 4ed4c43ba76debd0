"""Shared fixtures: small scenes that the exact sphere series computes in milliseconds."""

import contextlib
import os
import subprocess
import sys

import numpy as np
import pytest

from anc_audio.acoustics.scene import SceneSpec
from anc_audio.acoustics.sources import Source
from anc_audio.geometry import Body

C = 343.2

# The JACK tests run their own server under this name and never touch the default one: on a lab machine
# that one drives the real interface (the tests would play into its loudspeakers) and has its own
# settings. Set before anything starts PortAudio or libjack in this process (nothing imported above
# does), and inherited by every process the tests start (sim-jack, calibrate), it is the only server
# they see.
# A fixed name, not one per run: a server that dies without unregistering (SIGKILL) leaves its entry in
# libjack's registry of at most 8 servers, and only a later server of the same name reclaims it.
JACK_SERVER = "anc-audio-test"
# Frames per JACK period of the tests' dummy servers. The rigs' blocks are 256: PortAudio splits each period
# into those. Measured here with jackd not real-time and two busy processes beside it: 256-frame periods
# spoiled 8 of 16 takes of 1.3 s through sim-jack, 1024-frame ones none of 11 (a shared CI machine is busier).
JACK_PERIOD = 1024
os.environ["JACK_DEFAULT_SERVER"] = JACK_SERVER


@pytest.fixture
def sphere_spec():
    """A rigid sphere of radius 0.5 m, three monopoles and six receivers around it."""
    rng = np.random.default_rng(1)
    rec = rng.normal(size=(6, 3))
    rec *= rng.uniform(0.7, 3.0, (6, 1)) / np.linalg.norm(rec, axis=1, keepdims=True)
    src = rng.normal(size=(3, 3))
    src *= rng.uniform(0.8, 4.0, (3, 1)) / np.linalg.norm(src, axis=1, keepdims=True)
    sources = tuple(Source("point", tuple(p), 1.204) for p in src)
    return SceneSpec(Body("sphere", (1.0, 1.0, 1.0)), "series", sources, tuple(map(tuple, rec)), C)


SPHERE_RIG = {
    "name": "sphere-test",
    "description": "a rigid sphere with a few transducers, for fast simulator tests",
    "backend": "sim",
    "device": {"samplerate_hz": 48000, "blocksize": 256},
    "channels": {"inner": ["1-4"], "outer": ["5-7"], "reference": 8, "actuators": ["1-3"], "primary": 4},
    "control": {"frequency_hz": 280, "rate_hz": 1200, "taps": 6},
    "scene": {
        "body": {"shape": "sphere", "radius": 0.3},
        "inner": {"arc": {"radius": 0.4, "count": 4, "start_deg": -60, "stop_deg": 60}},
        "actuators": {"arc": {"radius": 0.8, "count": 3, "start_deg": -40, "stop_deg": 40}},
        "outer": {"arc": {"radius": 1.5, "count": 3, "start_deg": -50, "stop_deg": 50}},
        "primary": {"point": [4.0, 0.5, 0.0], "level_pa": 1.0},
        "band_hz": [40, 600],
        "frequency_step_hz": 10,
    },
}


@pytest.fixture(scope="session")
def scene_cache(tmp_path_factory):
    """One scene cache for the whole session (the sphere series takes a second per rig)."""
    return tmp_path_factory.mktemp("scenes")


@pytest.fixture
def make_rig(tmp_path):
    """Build the sphere test rig, with keys of the YAML changed by `changes` (dotted paths)."""
    import copy

    from anc_audio import rig

    def build(**changes):
        d = copy.deepcopy(SPHERE_RIG)
        for dotted, value in changes.items():
            node = d
            *parents, last = dotted.split("__")
            for p in parents:
                node = node.setdefault(p, {})
            if value is None:
                node.pop(last, None)
            else:
                node[last] = value
        return rig.from_dict(d, str(tmp_path / "sphere-test.yaml"))

    return build


def _jack_client(name="anc-audio-probe", server=None):
    try:
        import jack

        return jack.Client(name, no_start_server=True, servername=server or JACK_SERVER)
    except Exception:  # noqa: BLE001 - no library or no server
        return None


@contextlib.contextmanager
def sim_jack_client(name, rig="paper-config3"):
    """`anc-audio sim-jack RIG --no-noise --name NAME` in its own process, as a user runs it: a virtual sound
    card on the tests' own JACK server (the jack_server fixture must be running). Yields its name. Stopped by
    SIGTERM, as a service manager stops it: it closes its client, says its figures and exits with 143."""
    proc = subprocess.Popen([sys.executable, "-m", "anc_audio", "sim-jack", rig, "--no-noise", "--name", name],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    line = proc.stdout.readline()
    if "ready" not in line:
        proc.kill()
        pytest.fail(f"sim-jack did not start: {line}{proc.stdout.read()}")
    try:
        yield name
    except BaseException:
        proc.terminate()
        proc.wait(10)
        raise
    proc.terminate()
    out = proc.communicate(timeout=10)[0]
    assert proc.returncode == 143 and "periods simulated" in out and "Interrupted by user (SIGTERM)" in out, out


def start_jackd(name, rate=48000, period=JACK_PERIOD):
    """Start ``jackd -n NAME -d dummy`` (real-time scheduling where the machine allows it); returns the process.

    Skips where JACK is not installed, except under CI (``CI`` set), where that is a failure.
    """
    import shutil
    import subprocess
    import time

    if shutil.which("jackd") is None:
        if os.environ.get("CI"):
            pytest.fail("jackd is not installed (apt install jackd2)")
        pytest.skip("jackd is not installed")
    import tempfile

    other = _jack_client(server=name)
    if other is not None:
        other.close()
        pytest.fail(f"a JACK server named {name!r} is already running (another test run?): stop it first")
    log = tempfile.TemporaryFile("w+")
    for mode in (["-R", "-P", "70"], ["--no-realtime"]):  # real-time where the machine allows it
        proc = subprocess.Popen(["jackd", "-n", name, *mode, "-d", "dummy", "-r", str(rate), "-p", str(period)],
                                stdout=log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline:
            time.sleep(0.1)
            client = _jack_client(server=name)
            if client is not None:
                client.close()
                if proc.poll() is None:
                    return proc
            if proc.poll() is not None:
                break
        proc.terminate()
        proc.wait()
    log.seek(0)
    pytest.fail(f"jackd -n {name} -d dummy did not start: {log.read()[-600:]}")


def _reread_portaudio():
    import sys

    sd = sys.modules.get("sounddevice")
    if sd is not None:  # PortAudio started before the server: re-read its devices
        sd._terminate()
        sd._initialize()


@pytest.fixture(scope="session")
def jack_server():
    """Our own JACK server (``JACK_SERVER``, dummy driver, 48 kHz, ``JACK_PERIOD`` frames) for the session."""
    proc = start_jackd(JACK_SERVER)
    _reread_portaudio()
    yield JACK_SERVER
    import sys

    sd = sys.modules.get("sounddevice")
    if sd is not None:  # PortAudio aborts the process at exit if its JACK server went first
        while sd._initialized:
            sd._terminate()
    proc.terminate()
    proc.wait()


@pytest.fixture(scope="session")
def calibrated_sphere(tmp_path_factory):
    """The sphere test rig (short sweeps) calibrated once for the session, for tests that only read the
    calibration: (rig, calibration, its folder's parent, also the scene cache)."""
    import copy

    from anc_audio import rig as rigs
    from anc_audio.backends import open_backend
    from anc_audio.calibration import calibrate

    tmp = tmp_path_factory.mktemp("calibrated-sphere")
    d = copy.deepcopy(SPHERE_RIG)
    d["calibration"] = {"sweep_s": 1.0, "tail_s": 0.3}
    rig = rigs.from_dict(d, str(tmp / "sphere-test.yaml"))
    cal = calibrate(rig, open_backend(rig, cache_dir=tmp), tmp / "cal", figures=False, say=lambda line: None)
    return rig, cal, tmp


@pytest.fixture
def calibrated(make_rig, scene_cache, calibrated_sphere, tmp_path):
    """The sphere test rig (short sweeps), a fresh loopback backend and a copy of the session's calibration
    of it in ``tmp_path / "cal"`` (a test may damage or replace it): (rig, backend, calibration)."""
    import shutil

    from anc_audio.backends import open_backend
    from anc_audio.calibration import store

    rig = make_rig(calibration__sweep_s=1.0, calibration__tail_s=0.3)
    shutil.copytree(calibrated_sphere[2] / "cal", tmp_path / "cal")
    backend = open_backend(rig, cache_dir=scene_cache)
    return rig, backend, store.load(tmp_path / "cal", rig, backend)
