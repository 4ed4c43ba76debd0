"""The simulator as a JACK client: a virtual multichannel interface for the sound-card backend.

:class:`JackSimulator` registers one JACK output port per device input of the
rig (``capture_01`` ...: what the mics record) and one input port per device
output (``playback_01`` ...: the loudspeaker drives). PortAudio lists the
client as a device of that name, so the sound-card backend opened with
``device.name`` set to it runs the real PortAudio callback path, on a
``jackd -d dummy`` server, without hardware. The JACK process callback runs
:meth:`Simulator.process` on each period.
"""

import threading

import numpy as np

from ..errors import AncError, DeviceError

INSTALL_JACK = ("the JACK client library is missing: pip install 'anc-audio[jack]' (jack-client) and install "
                "the system package jackd2 (Debian/Ubuntu: sudo apt install jackd2)")
NO_SERVER = "no JACK server is running: start one, e.g. jackd -d dummy -r {rate} -p {block}"


class JackSimulator:
    """Run `simulator` as the JACK client `name` until :meth:`close`.

    Parameters
    ----------
    simulator : Simulator
    name : str
        JACK client name, and the PortAudio device name of the virtual interface.
    """

    def __init__(self, simulator, name="anc-sim"):
        try:
            import jack
        except (ImportError, OSError):
            raise DeviceError(INSTALL_JACK) from None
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
        self.periods = 0
        self.error = None
        width = len(str(max(simulator.inputs, simulator.outputs)))
        self._capture = [self.client.outports.register(f"capture_{i + 1:0{width}d}")
                         for i in range(simulator.inputs)]
        self._playback = [self.client.inports.register(f"playback_{i + 1:0{width}d}")
                          for i in range(simulator.outputs)]
        self._dac = np.zeros((max(self.client.blocksize, 1) * 8, simulator.outputs), np.float32)
        self._lock = threading.Lock()
        self.lost = None  # why the JACK server let the client go (it stopped, or threw the client out)
        self.client.set_process_callback(self._process)
        self.client.set_xrun_callback(self._xrun)
        self.client.set_shutdown_callback(self._shutdown)
        self.client.activate()

    def _process(self, frames):
        try:
            dac = self._dac[:frames]
            for i, port in enumerate(self._playback):
                dac[:, i] = port.get_array()
            adc = self.simulator.process(dac)
            for i, port in enumerate(self._capture):
                port.get_array()[:] = adc[:, i]
            self.periods += 1
        except Exception as exc:  # noqa: BLE001 - keep it for the main thread, play silence
            if self.error is None:
                self.error = exc
            for port in self._capture:
                port.get_array().fill(0)

    def _xrun(self, delay_usecs):
        self.xruns += 1

    def _shutdown(self, status, reason):
        self.lost = reason or "the server stopped"

    def close(self):
        """Leave the JACK graph (nothing to leave once the server is gone)."""
        if self.lost is None:
            self.client.deactivate()
            self.client.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


COMMANDS = "remove | insert [DX DY DZ] | temperature C | fault dead_mic|clipping|xrun [CHANNEL] | clear | quit"


def command(sim, line):
    """Apply one `sim-jack` command line to a simulator (what a person in the room would do); returns the reply."""
    words = line.split()
    if not words:
        return ""
    cmd, rest = words[0], words[1:]
    try:
        if cmd == "remove":
            sim.remove_body()
        elif cmd == "insert":
            sim.insert_body(tuple(float(v) for v in rest) if rest else None)
        elif cmd == "temperature":
            sim.set_temperature(float(rest[0]))
        elif cmd == "fault":
            sim.inject_fault(rest[0], channel=int(rest[1]) if len(rest) > 1 else None)
        elif cmd == "clear":
            sim.clear_faults()
        else:
            return f"error: unknown command {cmd!r} (commands: {COMMANDS})"
    except (ValueError, IndexError, AncError) as exc:
        return f"error: {line.strip()}: {exc}"
    return f"ok {line.strip()}"
