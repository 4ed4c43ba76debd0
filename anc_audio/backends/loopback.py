"""The loopback backend: a simulated rig that behaves like a sound card (``backend: sim``).

The stream runs the block callback in its own thread, as PortAudio does: block
b's ``indata`` is what the mics recorded while block b-1's ``outdata`` played
(block 0's is zeros),
so the round trip from an output sample to the same instant's input is one
block plus the simulator's converter latency. It runs as fast as the CPU
allows, or paced to the wall clock (``paced=True``) for demos.

An xrun injected into the simulator drops one block: the loudspeakers play
silence instead of it and the next callback's status has ``input_overflow``
and ``output_underflow`` set, as after a late callback on hardware.
"""

import threading
import time as _time

import numpy as np

from .simulator import Simulator
from .stream import CallbackAbort, CallbackFlags, CallbackStop, Guard, StreamTime


class LoopbackBackend:
    """A rig's simulator, opened as an audio device.

    Parameters
    ----------
    rig : Rig
    simulator : Simulator, optional
        Default: built from the rig (the scene from its cache).
    paced : bool
        Run at the wall clock's pace instead of as fast as possible.
    **kwargs
        Passed to :class:`Simulator` when it is built here (``noise``, ``transfer`` ...).
    """

    name = "loopback simulator"

    def __init__(self, rig, simulator=None, paced=False, **kwargs):
        self.rig = rig
        self.blocksize = rig.device.blocksize
        self.simulator = simulator or Simulator(rig, max_frames=max(8 * self.blocksize, 4096), **kwargs)
        if self.blocksize > self.simulator.max_frames:
            raise ValueError(f"block size {self.blocksize} exceeds the simulator's {self.simulator.max_frames}")
        self.samplerate_hz = self.simulator.rate_hz
        self.inputs, self.outputs = self.simulator.inputs, self.simulator.outputs
        self.paced = bool(paced)

    def source_model(self, frequencies):
        """The simulator's source model (:meth:`Simulator.source_model`) as measured through this backend: its
        stream's block of delay on every swept path (a model measured through the same interface has it; a
        primary measured against the reference input has it on both, and not at all)."""
        f = np.asarray(frequencies, float)
        D = self.simulator.source_model(f)
        swept = slice(None) if self.simulator.primary_internal is False else slice(None, -1)
        D[:, :, swept] *= np.exp(-2j * np.pi * f * self.blocksize / self.samplerate_hz)[:, None, None]
        return D

    def stream(self, callback, finished_callback=None):
        """A stream (not started) that runs `callback` block by block."""
        return LoopbackStream(self, callback, finished_callback)


class LoopbackStream:
    """A running simulated stream; start/stop/close, or use it as a context manager."""

    def __init__(self, backend, callback, finished_callback=None):
        self.backend = backend
        self._guard = Guard(callback)
        self._finished_callback = finished_callback
        self._thread = None
        self._stop = threading.Event()
        self.samplerate = backend.samplerate_hz
        self.blocksize = backend.blocksize
        self.channels = (backend.inputs, backend.outputs)
        self.latency = (backend.blocksize / self.samplerate, backend.simulator.latency_samples / self.samplerate)
        self.blocks = 0
        self.xruns = 0
        self.stalled = False

    @property
    def callbacks(self):
        """Callbacks run so far."""
        return self._guard.calls

    @property
    def active(self):
        """True while the callback is being called."""
        return self._thread is not None and self._thread.is_alive()

    def start(self):
        """Start calling the callback (in a thread of its own)."""
        if self.active:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="anc-audio loopback", daemon=True)
        self._thread.start()

    def stop(self, ignore_errors=False):
        """Let the current block finish, then stop; raises an exception kept from the callback."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()
        if not ignore_errors:
            self._guard.reraise()

    abort = stop

    def close(self, ignore_errors=False):
        """Stop (the stream cannot be restarted afterwards in sounddevice either)."""
        self.stop(ignore_errors)

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.close(ignore_errors=exc[0] is not None)

    def _run(self):
        sim = self.backend.simulator
        B, fs = self.blocksize, self.samplerate
        zeros = np.zeros((B, self.backend.outputs), np.float32)
        outdata = np.zeros((B, self.backend.outputs), np.float32)
        # nothing was recorded before the stream started: the first block reads zeros, and the simulation
        # starts with the first output block (so that any block size gives the same signals)
        indata = np.zeros((B, self.backend.inputs), np.float32)
        status = CallbackFlags()
        start = _time.monotonic()
        try:
            while not self._stop.is_set():
                now = self.blocks * B / fs
                t = StreamTime(inputBufferAdcTime=now - B / fs, outputBufferDacTime=now, currentTime=now)
                outdata.fill(0)
                stopping = False
                try:
                    self._guard(indata, outdata, B, t, status)
                except CallbackStop:
                    stopping = True
                except CallbackAbort:
                    break
                self.blocks += 1
                status = CallbackFlags()
                if sim.take_xrun():  # this block is never played, its recording is lost
                    self.xruns += 1
                    status.input_overflow = status.output_underflow = True
                    indata[:] = sim.process(zeros)
                else:
                    indata[:] = sim.process(outdata)
                if stopping:
                    break
                if self.backend.paced:
                    wait = start + self.blocks * B / fs - _time.monotonic()
                    if wait > 0:
                        _time.sleep(wait)
        finally:
            if self._finished_callback is not None:
                self._finished_callback()
