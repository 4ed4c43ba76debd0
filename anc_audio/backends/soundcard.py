"""The sound-card backend (``backend: soundcard``): a PortAudio duplex stream through python-sounddevice.

sounddevice is imported here, when a device is used, so that everything else
runs without PortAudio. The device is chosen the way sounddevice chooses it:
``device.name`` is a substring of the device name (or an index); the stream
opens ``device.inputs`` x ``device.outputs`` channels and the rig's channel
numbers pick mics and loudspeakers among them. Settings are checked with
``check_input_settings`` / ``check_output_settings`` before the stream opens,
so that a wrong rate or channel count is a one-line :class:`DeviceError`.
"""

from ..errors import DeviceError
from .stream import CallbackAbort, CallbackStop, Guard

INSTALL_PORTAUDIO = ("PortAudio is not installed: install the system package libportaudio2 "
                     "(Debian/Ubuntu: sudo apt install libportaudio2; Fedora: sudo dnf install portaudio; "
                     "macOS: brew install portaudio)")


def sounddevice(refresh=False):
    """The sounddevice module; with `refresh`, PortAudio re-reads the devices (for hot-plugged or JACK ones)."""
    try:
        import sounddevice as sd
    except OSError:
        raise DeviceError(INSTALL_PORTAUDIO) from None
    if refresh:
        sd._terminate()
        sd._initialize()
    return sd


def list_devices(refresh=False):
    """Every PortAudio device: index, name, host API, channel counts and default rate."""
    sd = sounddevice(refresh)
    apis = sd.query_hostapis()
    defaults = sd.default.device
    out = []
    for d in sd.query_devices():
        out.append({
            "index": d["index"], "name": d["name"], "hostapi": apis[d["hostapi"]]["name"],
            "inputs": d["max_input_channels"], "outputs": d["max_output_channels"],
            "default_samplerate_hz": d["default_samplerate"],
            "default": d["index"] in tuple(defaults),
        })
    return out


def _describe(devices):
    if not devices:
        return "PortAudio sees no devices"
    return "devices: " + "; ".join(f"{d['index']} {d['name']!r} ({d['inputs']} in, {d['outputs']} out)"
                                   for d in devices)


def find_device(name, kind, refresh=True):
    """Index of the `kind` ('input' or 'output') device matching `name` (substring, index or None)."""
    sd = sounddevice()
    for attempt in range(2):
        try:
            return sd.query_devices(name, kind)["index"]
        except (ValueError, sd.PortAudioError) as exc:
            if attempt == 0 and refresh:
                sd = sounddevice(refresh=True)  # a device that appeared after PortAudio started
                continue
            what = f"no {kind} device matches {name!r}" if name is not None else f"no default {kind} device"
            if "Multiple" in str(exc):
                what = f"several {kind} devices match {name!r}: give more of the name or the index"
            raise DeviceError(f"device.name: {what} ({_describe(list_devices())})") from None


class SoundcardBackend:
    """A rig's audio interface, opened through PortAudio.

    Parameters
    ----------
    rig : Rig
    device : str or int, optional
        Overrides the rig's ``device.name`` (e.g. ``'anc-sim'`` for the JACK simulator).
    """

    def __init__(self, rig, device=None):
        self.rig = rig
        dev = rig.device
        self.device_name = dev.name if device is None else device
        self.samplerate_hz = dev.samplerate_hz
        self.blocksize = dev.blocksize
        self.inputs, self.outputs = dev.inputs, dev.outputs
        self.latency = dev.latency
        sd = sounddevice()
        self._in = find_device(self.device_name, "input")
        self._out = find_device(self.device_name, "output")
        self.name = sd.query_devices(self._in)["name"]
        for kind, index, count, check in (("input", self._in, self.inputs, sd.check_input_settings),
                                          ("output", self._out, self.outputs, sd.check_output_settings)):
            info = sd.query_devices(index)
            have = info[f"max_{kind}_channels"]
            if have < count:
                raise DeviceError(f"device.{kind}s: device {info['name']!r} has {have} {kind} channels, "
                                  f"the rig opens {count}")
            try:
                check(device=index, channels=count, dtype="float32", samplerate=self.samplerate_hz)
            except sd.PortAudioError as exc:
                raise DeviceError(f"device.samplerate_hz: device {info['name']!r} refuses {count} {kind} channels "
                                  f"at {self.samplerate_hz} Hz ({exc.args[0] if exc.args else exc}; its default "
                                  f"rate is {info['default_samplerate']:g} Hz)") from None

    def stream(self, callback, finished_callback=None):
        """A PortAudio duplex stream (not started) running `callback`."""
        sd = sounddevice()
        guard = Guard(callback)

        def wrapped(indata, outdata, frames, time, status):
            try:
                guard(indata, outdata, frames, time, status)
            except CallbackStop:
                raise sd.CallbackStop from None
            except CallbackAbort:
                raise sd.CallbackAbort from None

        try:
            stream = sd.Stream(device=(self._in, self._out), samplerate=self.samplerate_hz,
                               blocksize=self.blocksize, channels=(self.inputs, self.outputs), dtype="float32",
                               latency=self.latency, callback=wrapped, finished_callback=finished_callback)
        except sd.PortAudioError as exc:
            raise DeviceError(f"device {self.name!r}: cannot open the stream: {exc.args[0] if exc.args else exc}")
        return SoundcardStream(stream, guard)


CLOSE_S = 3.0  # PortAudio gets this long to stop or close a stream before it is left behind
_stuck = []  # PortAudio calls that did not return: the process must exit without PortAudio's clean-up


def stuck():
    """True when a PortAudio call was left hanging (a dead JACK server): exit with os._exit, as
    PortAudio's own clean-up at exit would hang too."""
    return bool(_stuck)


def _bounded(call, what):
    """Run a PortAudio call in a thread of its own and wait at most CLOSE_S for it (Ctrl+C still works)."""
    import threading

    t = threading.Thread(target=call, name=f"anc-audio {what}", daemon=True)
    _stuck.append(what)  # until it returns: a Ctrl+C during the wait leaves it counted
    t.start()
    t.join(CLOSE_S)
    if t.is_alive():
        return False
    _stuck.remove(what)
    return True


class SoundcardStream:
    """A sounddevice stream that raises the callback's errors again in the main thread.

    Stopping and closing never hang the caller: a device that stopped answering (a JACK server that
    died) can leave PortAudio's close waiting for ever, or abort the process on an assertion. A stream
    marked ``stalled`` is never touched again, one whose stop or close takes more than CLOSE_S is left
    behind, and :func:`stuck` tells the command line to exit without PortAudio's clean-up.
    """

    def __init__(self, stream, guard):
        self._stream = stream
        self._guard = guard
        self.samplerate = stream.samplerate
        self.blocksize = stream.blocksize
        self.channels = stream.channels
        self.latency = stream.latency
        self.stalled = False
        self._closed = False

    @property
    def active(self):
        return self._stream.active

    @property
    def cpu_load(self):
        return self._stream.cpu_load

    @property
    def callbacks(self):
        """Callbacks run so far."""
        return self._guard.calls

    def start(self):
        self._stream.start()

    def _end(self, method):
        if self._closed:
            return
        if self.stalled:  # the device does not answer: leave the stream to the process's exit
            # PortAudio's abort and close talk to the device: on a JACK server that died they fail, and the
            # close's clean-up asserts (Debian's PortAudio aborts the process: CleanUpStream, pa_jack.c).
            self._closed = True
            _stuck.append("stream left behind")
            return
        calls = {"stop": lambda: self._stream.stop(ignore_errors=True),
                 "abort": lambda: self._stream.abort(ignore_errors=True),
                 "close": lambda: (self._stream.abort(ignore_errors=True), self._stream.close(ignore_errors=True))}
        self._closed = method == "close"
        if not _bounded(calls[method], f"stream {method}"):
            self._closed = True  # left behind: never touched again
            if self._guard.exception is None:
                self._guard.exception = DeviceError(f"the device stopped answering: PortAudio did not {method} "
                                                    f"the stream within {CLOSE_S:g} s")

    def stop(self, ignore_errors=False):
        self._end("stop")
        if not ignore_errors:
            self._guard.reraise()

    def abort(self, ignore_errors=False):
        self._end("abort")
        if not ignore_errors:
            self._guard.reraise()

    def close(self, ignore_errors=False):
        self._end("close")
        if not ignore_errors:
            self._guard.reraise()

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.close(ignore_errors=exc[0] is not None)
