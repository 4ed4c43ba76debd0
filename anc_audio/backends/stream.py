"""The stream contract shared by every backend (docs/design.md section 4).

A backend is opened from a rig and runs a block callback with
python-sounddevice's signature and meaning::

    callback(indata, outdata, frames, time, status)

``indata`` is frames x device inputs (float32, full scale 1), ``outdata`` is
frames x device outputs, to be filled in place; ``status`` has sounddevice's
flag attributes (``input_overflow``, ``output_underflow``, ...) and is true
when any is set. Raising :class:`CallbackStop` ends the stream after the block,
:class:`CallbackAbort` at once. Any other exception is kept, aborts the stream
and is raised again in the main thread by ``stop()``, ``close()`` or the end of
a ``with`` block.

:func:`playrec` plays a signal and records every input through that callback,
the way a calibration take does, on any backend.
"""

import contextlib
import gc
import threading
from dataclasses import dataclass, fields

import numpy as np

from ..dsp import FADE_S
from ..errors import DeviceError
from ..signals import Interrupted, Interrupts  # noqa: F401 - the takes' signals (and their old home)
from ..xrun import is_xrun


class CallbackStop(Exception):
    """Raise in a callback to stop the stream after this block (sounddevice.CallbackStop)."""


class CallbackAbort(Exception):
    """Raise in a callback to abort the stream at once (sounddevice.CallbackAbort)."""


@dataclass
class CallbackFlags:
    """Status flags of a block, with sounddevice's names."""

    input_underflow: bool = False
    input_overflow: bool = False
    output_underflow: bool = False
    output_overflow: bool = False
    priming_output: bool = False

    def __bool__(self):
        return any(getattr(self, f.name) for f in fields(self))

    def __str__(self):
        return "\n".join(f.name.replace("_", " ") for f in fields(self) if getattr(self, f.name))

    def __ior__(self, other):
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) or bool(getattr(other, f.name, False)))
        return self


@dataclass
class StreamTime:
    """Times of a block in seconds on the stream's clock (sounddevice's names)."""

    inputBufferAdcTime: float
    outputBufferDacTime: float
    currentTime: float


class Guard:
    """Wraps a user callback: keeps the first exception that is not a stop or abort request.

    Both backends run their callbacks through it, so that an error in a
    callback looks the same everywhere: the stream aborts and :meth:`reraise`
    raises the error again in the thread that owns the stream.
    """

    def __init__(self, callback):
        self.callback = callback
        self.exception = None
        self.calls = 0  # callbacks so far: the main thread watches it for a device that stopped answering

    def __call__(self, indata, outdata, frames, time, status):
        self.calls += 1
        try:
            self.callback(indata, outdata, frames, time, status)
        except (CallbackStop, CallbackAbort):
            raise
        except Exception as exc:  # noqa: BLE001 - any error in a callback must end the stream
            if self.exception is None:
                self.exception = exc
            outdata.fill(0)
            raise CallbackAbort from exc

    def reraise(self):
        """Raise the kept exception, once."""
        exc, self.exception = self.exception, None
        if exc is not None:
            raise exc


MAX_FRAMES = 16384  # the longest block a callback is given (device.blocksize's bound)
STALL_S = 2.0  # a stream whose callbacks stop this long is reported (a JACK server killed, a device pulled)


class Watchdog:
    """Watches a running stream from the thread that waits for it: its callbacks must keep coming.

    Parameters
    ----------
    stream
        A started stream of either backend (its ``callbacks`` count the blocks run).
    timeout_s : float, optional
        The stream must finish within this long.
    stall_s : float
        Callbacks missing this long mean the device stopped answering.
    """

    def __init__(self, stream, timeout_s=None, stall_s=STALL_S):
        import time

        self.stream, self.timeout_s, self.stall_s = stream, timeout_s, stall_s
        self.start = self.since = time.monotonic()
        self.calls = -1

    def touch(self):
        """The caller held the stream on purpose (a simulated one): restart the count of silence."""
        import time

        self.since = time.monotonic()

    def wait(self, done, poll_s=0.1):
        """True when `done` is set; False after `poll_s` (the caller updates its display, then calls again).

        Raises
        ------
        DeviceError
            No callback for `stall_s` seconds ("the device stopped answering"; the stream is marked
            ``stalled``, so that closing it does not wait on the device), or the time-out passed.
        """
        import time

        if done.wait(poll_s):
            return True
        now = time.monotonic()
        calls = self.stream.callbacks
        if calls != self.calls:
            self.calls, self.since = calls, now
        elif now - self.since > self.stall_s:
            self.stream.stalled = True
            raise DeviceError(f"the device stopped answering: no audio callback for {now - self.since:.1f} s "
                              f"after {calls} blocks (did the audio server stop, or the interface go away?)")
        if self.timeout_s is not None and now - self.start > self.timeout_s:
            self.stream.stalled = True
            raise DeviceError(f"the stream did not finish within {self.timeout_s:.0f} s: is the audio device "
                              "running?")
        return False


@contextlib.contextmanager
def no_stalls(switch_interval_s=0.0005):
    """Keep the process from stalling the audio callback's thread while a stream runs.

    The cyclic garbage collector is held (a full collection of a large heap
    stops every Python thread for several milliseconds, more than a block;
    nothing on the real-time path makes reference cycles); the GIL's switch
    interval drops from 5 ms to `switch_interval_s`, so that the callback
    waits at most that long for a busy thread to hand the GIL over; and BLAS
    runs on the calling thread only (its worker threads would wake for the
    callback's small matrix products and wait for cores the stream needs).
    """
    import sys

    from threadpoolctl import threadpool_limits

    was, interval = gc.isenabled(), sys.getswitchinterval()
    gc.collect()
    gc.disable()
    sys.setswitchinterval(switch_interval_s)
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            yield
    finally:
        sys.setswitchinterval(interval)
        if was:
            gc.enable()


@dataclass
class Take:
    """What :func:`playrec` recorded.

    Attributes
    ----------
    recording : ndarray (frames, inputs) float32
        Every device input, sample n taken from the same callback block as
        sample n of the signal (so shifted by the stream's round trip).
    samplerate_hz : int
    xruns : int
        Blocks whose status reported an overflow or underflow.
    invalid_frames : int
        Frames with a NaN or Inf on some input (no interface records one; a simulated interface marks
        a period it could not simulate in time so), as bad as an xrun.
    status : CallbackFlags
        Every flag seen during the take.
    """

    recording: np.ndarray
    samplerate_hz: int
    xruns: int
    status: CallbackFlags
    invalid_frames: int = 0

    @property
    def clean(self):
        """True when nothing was lost or invented: no xrun, no invalid sample."""
        return self.xruns == 0 and self.invalid_frames == 0


def playrec(backend, signal, extra_frames=0, timeout_s=None):
    """Play `signal` on every output and record every input, through the block callback.

    Parameters
    ----------
    backend : Backend
        From :func:`anc_audio.backends.open_backend`.
    signal : ndarray (frames, outputs)
        Full scale; zeros where an output stays silent.
    extra_frames : int
        Frames of silence played and recorded after the signal (for the decay
        and the stream's round trip).
    timeout_s : float, optional
        Wall-clock limit (default: twice the take's duration plus 10 s).

    Returns
    -------
    Take
    """
    signal = np.asarray(signal, np.float32)
    if signal.ndim != 2 or signal.shape[1] != backend.outputs:
        raise DeviceError(f"signal must be frames x {backend.outputs} outputs, got shape {signal.shape}")
    total = signal.shape[0] + int(extra_frames)
    recording = np.zeros((total, backend.inputs), np.float32)
    flags = CallbackFlags()
    state = {"pos": 0, "xruns": 0, "fade_at": None}
    done = threading.Event()
    fade = int(round(FADE_S * backend.samplerate_hz))
    ramp = np.zeros(fade + MAX_FRAMES, np.float32)  # on Ctrl+C: from full gain to silence in FADE_S
    ramp[:fade] = np.linspace(1.0, 0.0, fade, endpoint=False)

    def callback(indata, outdata, frames, time, status):
        pos = state["pos"]
        n = min(frames, total - pos)
        if status:
            flags.__ior__(status)
            if is_xrun(status):
                state["xruns"] += 1
        recording[pos:pos + n] = indata[:n]
        outdata.fill(0)
        m = max(0, min(frames, signal.shape[0] - pos))
        outdata[:m] = signal[pos:pos + m]
        state["pos"] = pos + n
        if state["fade_at"] is not None:
            k = min(pos - state["fade_at"], fade)
            np.multiply(outdata[:m], ramp[k:k + m, None], out=outdata[:m])
            if k >= fade:
                raise CallbackStop  # a silent block played: close
        if state["pos"] >= total:
            raise CallbackStop

    stream = backend.stream(callback, finished_callback=done.set)
    limit = timeout_s if timeout_s is not None else 2 * total / backend.samplerate_hz + 10.0
    prefault(recording)
    with Interrupts() as interrupts, no_stalls(), stream:
        watchdog = Watchdog(stream, limit)
        while not watchdog.wait(done):
            if interrupts.requested and state["fade_at"] is None:
                state["fade_at"] = state["pos"]  # fade the outputs out while the stream runs, then stop
    if interrupts.requested:
        raise Interrupted(interrupts.signum)
    invalid = int(np.count_nonzero(~np.isfinite(recording).all(axis=1)))
    return Take(recording, backend.samplerate_hz, state["xruns"], flags, invalid)


def clean_take(backend, signal, retakes, name, noted=None, extra_frames=0):
    """:func:`playrec` again after a take that lost or invented something, at most `retakes` times.

    ``noted(what)`` hears of each spoiled take (``"3 xrun(s)"``); after the last one spoils too, a
    :class:`DeviceError` names the take. Returns the clean take's recording.
    """
    for _ in range(retakes + 1):
        take = playrec(backend, signal, extra_frames)
        if take.clean:
            return take.recording
        if noted is not None:
            noted(f"{take.xruns} xrun(s)" if take.xruns else f"{take.invalid_frames} frames of NaN or Inf")
    raise DeviceError(f"take {name!r}: xruns in all {retakes + 1} attempts: raise device.blocksize or close other "
                      "audio programs")


def prefault(*arrays):
    """Write every page of `arrays` before a stream runs, so that the callback never waits on the kernel.

    ``np.zeros`` maps its pages lazily: the first write to each is a page fault, and on a virtual machine
    one fault can take milliseconds. Measured here through JACK: a 20 s take into a fresh recording
    array had 57 callbacks over 1 ms (up to 7 ms, more than the 5.3 ms period) and 59 xruns; the same
    take into a written array had none, its slowest callback 0.3 ms.
    """
    for a in arrays:
        a.fill(0)
