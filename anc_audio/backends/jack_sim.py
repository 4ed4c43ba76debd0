"""The simulator as a JACK client: a virtual multichannel interface for the sound-card backend.

:class:`JackSimulator` registers one JACK output port per device input of the
rig (``capture_01`` ...: what the mics record) and one input port per device
output (``playback_01`` ...: the loudspeaker drives). PortAudio lists the
client as a device of that name, so the sound-card backend opened with
``device.name`` set to it runs the real PortAudio callback path, on a
``jackd -d dummy`` server, without hardware. JACK's real-time thread runs a
compiled callback that only moves samples (:mod:`anc_audio.backends.jack_kernels`);
a worker thread runs :meth:`Simulator.process` on each period, a few periods
ahead of when JACK plays its recording.
"""

import threading

import numpy as np

from ..errors import AncError, DeviceError

INSTALL_JACK = ("the JACK client library is missing: pip install 'anc-audio[jack]' (jack-client) and install "
                "the system package jackd2 (Debian/Ubuntu: sudo apt install jackd2)")
NO_SERVER = "no JACK server is running: start one, e.g. jackd -d dummy -r {rate} -p {block}"


DEPTH = 4  # periods between a drive and the recording simulated from it (the worker's slack: 21 ms at 256)
SLOTS = 16  # periods in each ring


class JackSimulator:
    """Run `simulator` as the JACK client `name` until :meth:`close`.

    JACK's real-time thread runs only a compiled callback (:mod:`anc_audio.backends.jack_kernels`) that
    copies the ports to and from rings of periods: it never waits for the GIL, allocates or logs, so the
    client never misses JACK's deadline. A worker thread simulates each period from the ring and hands
    the recording back `depth` periods later; a period it has not simulated by then is recorded as NaN
    (takes are retaken, the controller stops: it cannot pass for a measurement) and counted in
    :attr:`late`; it is never a JACK xrun. The round trip
    therefore has `depth` periods more than the loopback backend's (calibration measures it through the
    same client).

    Parameters
    ----------
    simulator : Simulator
    name : str
        JACK client name, and the PortAudio device name of the virtual interface.
    depth : int
        Periods of slack for the worker.
    """

    def __init__(self, simulator, name="anc-sim", depth=DEPTH):
        try:
            import jack
        except (ImportError, OSError):
            raise DeviceError(INSTALL_JACK) from None
        from . import jack_kernels as jk

        libs = jk.libraries()
        if libs is None:
            raise DeviceError(INSTALL_JACK)
        self._jack_lib, self._libc = libs
        self.simulator = simulator
        rig = simulator.rig
        try:
            self.client = jack.Client(name, no_start_server=True)
        except jack.JackOpenError:
            raise DeviceError(NO_SERVER.format(rate=simulator.rate_hz, block=rig.device.blocksize)) from None
        if self.client.samplerate != simulator.rate_hz:
            self.client.close()
            raise DeviceError(f"the JACK server runs at {self.client.samplerate} Hz, rig {rig.name} at "
                              f"{simulator.rate_hz} Hz (device.samplerate_hz)")
        self.name = self.client.name
        self.xruns = 0
        self.error = None
        self.lost = None  # why the JACK server let the client go (it stopped, or threw the client out)
        width = len(str(max(simulator.inputs, simulator.outputs)))
        self._capture = [self.client.outports.register(f"capture_{i + 1:0{width}d}")
                         for i in range(simulator.inputs)]
        self._playback = [self.client.inports.register(f"playback_{i + 1:0{width}d}")
                          for i in range(simulator.outputs)]
        frames = self.client.blocksize
        if frames > simulator.max_frames:
            self.client.close()
            raise DeviceError(f"the JACK server's period of {frames} frames is longer than the simulator's "
                              f"{simulator.max_frames}")
        self._layout(jk, frames, depth, jack)
        self._process = jk.compile_process(self._jack_lib, self._libc)
        self._stop = False
        self._worker = threading.Thread(target=self._work, name="anc-audio sim-jack worker", daemon=True)
        self._worker.start()
        self.client.set_xrun_callback(self._xrun)
        self.client.set_shutdown_callback(self._shutdown)
        err = jack._lib.jack_set_process_callback(self.client._ptr,
                                                  jack._ffi.cast("JackProcessCallback", self._process.address),
                                                  jack._ffi.cast("void *", self._mem.ctypes.data))
        if err:
            self.close()
            raise DeviceError(f"JACK refused the process callback of {self.name!r} (error {err})")
        self.client.activate()

    def _layout(self, jk, frames, depth, jack):
        """One block of memory for the callback: header, port addresses, rings, semaphore; every page written."""
        n_in, n_out = self.simulator.inputs, self.simulator.outputs
        sizes = {"ports": 8 * (n_in + n_out), "dac": 4 * SLOTS * frames * n_out, "adc": 4 * SLOTS * frames * n_in,
                 "sem": 64}
        offsets, pos = {}, 8 * jk.HEADER
        for k, size in sizes.items():
            pos = -(-pos // 64) * 64
            offsets[k] = pos
            pos += size
        self._mem = np.zeros(pos, np.uint8)
        self._mem.fill(0)  # a fresh page is a page fault: never in the real-time thread
        m = self._mem
        self._head = m[:8 * jk.HEADER].view(np.int64)
        self._head[[jk.FRAMES, jk.SLOTS, jk.DEPTH, jk.INPUTS, jk.OUTPUTS]] = frames, SLOTS, depth, n_in, n_out
        self._head[[jk.PORTS, jk.DAC, jk.ADC, jk.SEM]] = [offsets[k] for k in ("ports", "dac", "adc", "sem")]
        ports = m[offsets["ports"]:offsets["ports"] + sizes["ports"]].view(np.int64)
        ports[:] = [int(jack._ffi.cast("uintptr_t", p._ptr)) for p in self._capture + self._playback]
        self._dac = m[offsets["dac"]:offsets["dac"] + sizes["dac"]].view(np.float32).reshape(SLOTS, frames, n_out)
        self._adc = m[offsets["adc"]:offsets["adc"] + sizes["adc"]].view(np.float32).reshape(SLOTS, frames, n_in)
        self._sem = m.ctypes.data + offsets["sem"]
        if self._libc.sem_init(self._sem, 0, 0) != 0:
            raise DeviceError("cannot make the semaphore of the JACK client's worker")
        self._jk, self.depth = jk, depth

    @property
    def periods(self):
        """JACK periods the client has run."""
        return int(self._head[self._jk.WRITTEN])

    @property
    def late(self):
        """Periods recorded as NaN because the worker had not simulated them in time."""
        return int(self._head[self._jk.LATE] + self._head[self._jk.ODD])

    def _work(self):
        """Simulate every period the callback stored, in order; hand each recording back `depth` periods on."""
        import os

        jk, head = self._jk, self._head
        try:  # just above normal threads, below JACK's (where the system allows it)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(5))
        except (AttributeError, OSError):
            pass
        q = 0
        while True:
            self._libc.sem_wait(self._sem)  # ctypes lets the GIL go while it waits
            if self._stop:
                return
            while q < head[jk.WRITTEN]:
                written = int(head[jk.WRITTEN])
                if written - q >= SLOTS:  # so late that the drive was overwritten: skip, count as late
                    head[jk.LATE] += written - self.depth - q
                    q = written - self.depth
                    head[jk.COMPUTED] = q
                try:
                    self._adc[(q + self.depth) % SLOTS] = self.simulator.process(self._dac[q % SLOTS])
                except Exception as exc:  # noqa: BLE001 - keep it for the main thread, play silence
                    if self.error is None:
                        self.error = exc
                    self._adc[(q + self.depth) % SLOTS] = 0.0
                q += 1
                head[jk.COMPUTED] = q  # after the recording: the callback reads it once this says so

    def _xrun(self, delay_usecs):
        self.xruns += 1

    def _shutdown(self, status, reason):
        self.lost = reason or "the server stopped"

    def close(self):
        """Leave the JACK graph (nothing to leave once the server is gone), then stop the worker."""
        if self.lost is None:
            self.client.deactivate()
            self.client.close()
        self._stop = True
        self._libc.sem_post(self._sem)
        self._worker.join(2.0)
        if not self._worker.is_alive():
            self._libc.sem_destroy(self._sem)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def command(sim, line):
    """Apply one `sim-jack` command line to a simulator (what a person in the room would do); returns the reply."""
    from .events import COMMANDS, apply, parse_command

    try:
        event = parse_command(line, sim.rig)
        if event is None:
            return ""
        apply(sim, event)
    except AncError as exc:
        return f"error: {line.strip()}: {exc} (commands: {COMMANDS})"
    return f"ok {line.strip()}"


def serve(sim, name="anc-sim", duration_s=0.0, lines=None, say=None):
    """Run `sim` as the JACK client `name` (the virtual sound card of ``anc-audio sim-jack``) until
    `duration_s` seconds have passed (0: no limit), a ``quit`` line comes on `lines` (each other line is a
    :func:`command`, its reply said; the end of `lines` keeps it running) or Ctrl+C or SIGTERM (the client
    closed and its figures said, then the KeyboardInterrupt raised again); `say(line)` prints
    (default: to standard output at once). Returns the closed :class:`JackSimulator`.

    Raises
    ------
    DeviceError
        The JACK server let the client go (it stopped, or threw the client out).
    Exception
        The simulator's own error in the worker thread, raised again here.
    """
    import sys

    from .events import COMMANDS
    from .stream import no_stalls

    if say is None:
        def say(line):
            print(line, flush=True)
    if sim.drift is not None and sim.drift.spec.mic_offset_m > 0:
        sim.knocked_design()  # a drifting lab's knocked mics: their scene before the stream, not at the first move
    with no_stalls(), JackSimulator(sim, name=name) as js:
        say(f"JACK client {js.name!r} ready: {sim.inputs} capture ports (mics), {sim.outputs} playback ports "
            f"(loudspeakers), {sim.rate_hz} Hz, rig {sim.rig.name}")
        say(f"use it as the sound card: --backend soundcard --device {js.name} (or device.name: {js.name}); "
            f"commands on stdin: {COMMANDS}; Ctrl+C to stop")
        stop = threading.Event()
        timer = threading.Timer(duration_s, stop.set) if duration_s else None
        if timer is not None:
            timer.start()

        def commands():
            for line in sys.stdin if lines is None else lines:
                if line.strip() == "quit":
                    break
                reply = command(sim, line)
                if reply:
                    say(reply)
            else:
                return  # end of input: keep running until the duration or Ctrl+C
            stop.set()

        threading.Thread(target=commands, daemon=True).start()
        stopped = None
        try:
            while not stop.wait(0.2) and js.lost is None and js.error is None:
                pass
        except KeyboardInterrupt as exc:  # Ctrl+C or SIGTERM: the client closes and says its figures first
            stopped = exc
        finally:
            if timer is not None:
                timer.cancel()  # a stop before the duration: the process need not wait for the timer
        if js.lost is not None:
            raise DeviceError(f"the JACK server let {js.name!r} go after {js.periods} periods: {js.lost}")
        if js.error is not None:
            raise js.error
        say(f"{js.periods} periods simulated, {js.xruns} JACK xruns, {js.late} periods late (recorded as NaN)")
    if stopped is not None:
        raise stopped  # then the command ends as a signal ends it (130, 143)
    return js
