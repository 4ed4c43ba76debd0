"""Shared fixtures: small scenes that the exact sphere series computes in milliseconds."""

import numpy as np
import pytest

from anc_audio.acoustics.scene import SceneSpec
from anc_audio.acoustics.sources import Source
from anc_audio.geometry import Body

C = 343.2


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


def _jack_client(name="anc-audio-probe"):
    try:
        import jack

        return jack.Client(name, no_start_server=True)
    except Exception:  # noqa: BLE001 - no library or no server
        return None


@pytest.fixture(scope="session")
def jack_server():
    """A JACK server with the dummy driver at 48 kHz, 256 frames: the one running (CI starts it), or our own.

    Skips where JACK is not installed, except under CI (``CI`` set), where that is a failure.
    """
    import os
    import shutil
    import subprocess
    import time

    client = _jack_client()
    proc = None
    if client is None:
        if shutil.which("jackd") is None:
            if os.environ.get("CI"):
                pytest.fail("jackd is not installed (apt install jackd2)")
            pytest.skip("jackd is not installed")
        for mode in (["-R", "-P", "70"], ["--no-realtime"]):  # real-time where the machine allows it
            proc = subprocess.Popen(["jackd", *mode, "-d", "dummy", "-r", "48000", "-p", "256"],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            for _ in range(30):
                time.sleep(0.1)
                client = _jack_client()
                if client is not None or proc.poll() is not None:
                    break
            if client is not None:
                break
            proc.terminate()
        else:
            pytest.fail("jackd -d dummy did not start")
    rate, block = client.samplerate, client.blocksize
    client.close()
    import sys

    if proc is not None and "sounddevice" in sys.modules:  # PortAudio started before the server: re-read
        sys.modules["sounddevice"]._terminate()
        sys.modules["sounddevice"]._initialize()
    if (rate, block) != (48000, 256):
        pytest.fail(f"the running JACK server has {rate} Hz, {block} frames; the tests need 48000 Hz, 256")
    yield
    if proc is not None:
        import sys

        sd = sys.modules.get("sounddevice")
        if sd is not None:  # PortAudio aborts the process at exit if its JACK server went first
            while sd._initialized:
                sd._terminate()
        proc.terminate()
        proc.wait()
