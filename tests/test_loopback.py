"""The stream contract on the loopback backend: callback arguments, block sizes, stop, errors, xruns, pacing."""

import threading
import time

import numpy as np
import pytest

from anc_audio.backends import CallbackStop, open_backend, playrec
from anc_audio.errors import DeviceError


@pytest.fixture
def backend(make_rig, scene_cache):
    def build(blocksize=256, **kwargs):
        rig = make_rig(device__blocksize=blocksize)
        return open_backend(rig, noise=False, cache_dir=scene_cache, **kwargs)

    return build


def test_the_callback_gets_sounddevices_arguments(backend):
    be = backend()
    seen = []
    done = threading.Event()

    def callback(indata, outdata, frames, time, status):
        seen.append((indata.shape, indata.dtype, outdata.shape, outdata.dtype, frames, bool(status),
                     time.outputBufferDacTime))
        if len(seen) == 3:
            raise CallbackStop

    with be.stream(callback, finished_callback=done.set) as stream:
        assert done.wait(10)
    assert not stream.active
    assert seen[0][:6] == ((256, 8), np.float32, (256, 4), np.float32, 256, False)
    assert [s[6] for s in seen] == pytest.approx([0.0, 256 / 48000, 512 / 48000])


def test_a_take_is_the_same_for_any_block_size(backend):
    rng = np.random.default_rng(0)
    signal = (0.1 * rng.standard_normal((9000, 4))).astype(np.float32)
    takes = {b: playrec(backend(b), signal, extra_frames=3000) for b in (64, 256, 1000)}
    # sample n of a take comes from the same block as sample n of the signal: one block of round trip
    aligned = {b: t.recording[b:b + 9000] for b, t in takes.items()}
    assert np.abs(aligned[64] - aligned[256]).max() < 1e-6
    assert np.abs(aligned[1000] - aligned[256]).max() < 1e-6
    assert all(t.xruns == 0 and not t.status for t in takes.values())


def test_an_error_in_the_callback_aborts_and_is_raised_in_the_main_thread(backend):
    be = backend()
    done = threading.Event()

    def callback(indata, outdata, frames, time, status):
        raise ZeroDivisionError("in the callback")

    with pytest.raises(ZeroDivisionError, match="in the callback"):
        with be.stream(callback, finished_callback=done.set):
            assert done.wait(10)


def test_an_injected_xrun_drops_one_block_and_is_flagged(backend):
    be = backend()
    signal = np.zeros((4800, 4), np.float32)
    signal[:, 0] = 0.1
    clean = playrec(be, signal)
    be.simulator.inject_fault("xrun")
    take = playrec(be, signal)
    assert take.xruns == 1 and take.status.input_overflow and take.status.output_underflow
    assert clean.xruns == 0
    assert "input overflow" in str(take.status)


def test_a_paced_stream_keeps_to_the_wall_clock(backend):
    be = backend(paced=True)
    t0 = time.monotonic()
    playrec(be, np.zeros((24000, 4), np.float32))  # 0.5 s of audio
    assert time.monotonic() - t0 >= 0.45


def test_playrec_refuses_a_signal_for_another_device(backend):
    with pytest.raises(DeviceError, match=r"signal must be frames x 4 outputs, got shape \(100, 3\)"):
        playrec(backend(), np.zeros((100, 3)))
