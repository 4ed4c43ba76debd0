"""The stream contract shared by every backend (DESIGN.md section 6).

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

from ..errors import DeviceError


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


def is_xrun(status):
    """True when a block's status reports lost or invented samples."""
    return bool(getattr(status, "input_overflow", False) or getattr(status, "output_underflow", False)
                or getattr(status, "input_underflow", False) or getattr(status, "output_overflow", False))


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

    def __call__(self, indata, outdata, frames, time, status):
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
    status : CallbackFlags
        Every flag seen during the take.
    """

    recording: np.ndarray
    samplerate_hz: int
    xruns: int
    status: CallbackFlags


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
    state = {"pos": 0, "xruns": 0}
    done = threading.Event()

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
        if state["pos"] >= total:
            raise CallbackStop

    stream = backend.stream(callback, finished_callback=done.set)
    limit = timeout_s if timeout_s is not None else 2 * total / backend.samplerate_hz + 10.0
    with no_stalls(), stream:
        if not done.wait(limit):
            raise DeviceError(f"take did not finish within {limit:.0f} s: is the audio device running?")
    return Take(recording, backend.samplerate_hz, state["xruns"], flags)
