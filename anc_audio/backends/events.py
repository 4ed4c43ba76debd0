"""Changes to a simulated rig while it runs, as a person in the room would make them, or scripted.

One event is a mapping ``{at_s: SECONDS, event: KIND, ...}``:

==============  ==========================  ==================================================
event           keys                        what the simulator does
==============  ==========================  ==================================================
dead_mic        channel, noise_dbfs         the mic (or reference) on that input reads a flat zero, or
                                            only its preamp's hiss at noise_dbfs (RMS) if given
stuck_mic       channel                     that input's converter is stuck at a quarter of full scale
clipping        channel (all mics), gain_db  the preamp gains gain_db (30): the input clips
remove_body                                 the body is taken out of the field
insert_body     offset_m ([0, 0, 0])        the body is put back, moved by offset_m
temperature     celsius                     the air's temperature (every path's speed of sound)
xrun            (none)                      the next block is lost, as after a late callback
clear_faults                                every mic works again
primary_        hz, over_s (0)              the primary's tone glides to hz (several tones: the first
frequency                                   to hz, the others in proportion) over over_s, the phase
                                            continuous; for a primary the simulator plays (no
                                            channels.primary)
primary_off                                 the primary the simulator plays falls silent (a machine
                                            switched off, as a calibration without a primary output
                                            asks) ...
primary_on                                  ... and plays its tone again (the rig's control tones)
==============  ==========================  ==================================================

``channel`` is the 1-based input channel of a mic or of the reference. :func:`load` reads a YAML list of them
(``anc-audio run --events FILE``), :func:`parse_command` one line of ``sim-jack``'s standard input;
:func:`apply` makes the change. A moved box body needs a BEM scene: :func:`prepare` computes (and
caches) it before a stream starts.
"""

from dataclasses import dataclass

import numpy as np

from .._schema import ranges
from ..errors import AncError, RigError

KINDS = {  # event: (required keys, optional keys)
    "dead_mic": (("channel",), ("noise_dbfs",)),
    "stuck_mic": (("channel",), ()),
    "clipping": ((), ("channel", "gain_db")),
    "remove_body": ((), ()),
    "insert_body": ((), ("offset_m",)),
    "temperature": (("celsius",), ()),
    "xrun": ((), ()),
    "clear_faults": ((), ()),
    "primary_frequency": (("hz",), ("over_s",)),
    "primary_off": ((), ()),
    "primary_on": ((), ()),
}


@dataclass(frozen=True)
class Event:
    """One change to a simulated rig, at `at_s` seconds of audio from the start of the stream."""

    at_s: float
    kind: str
    channel: int = None
    gain_db: float = 30.0
    offset_m: tuple = None
    celsius: float = None
    noise_dbfs: float = None
    hz: float = None
    over_s: float = None

    def summary(self):
        """Plain data for a JSON summary (only the keys the event has)."""
        out = {"at_s": self.at_s, "event": self.kind}
        for k in ("channel", "offset_m", "celsius", "noise_dbfs", "hz", "over_s"):
            if getattr(self, k) is not None:
                out[k] = list(getattr(self, k)) if k == "offset_m" else getattr(self, k)
        if self.kind == "clipping":
            out["gain_db"] = self.gain_db
        return out


ALL_KEYS = ("at_s", "event", "channel", "gain_db", "offset_m", "celsius", "noise_dbfs", "hz", "over_s")


FAULTS = ("dead_mic", "stuck_mic", "clipping", "xrun")  # the simulator's inject_fault kinds


def _inputs(rig):
    """The input channels an event may name: the mics and the reference."""
    ch = rig.channels
    return set(ch.inner) | set(ch.outer) | ({ch.reference} if ch.reference is not None else set())


def _event(r, item, key, mics, rig=None):
    """One event from plain data, checked by the Reader `r` (messages name `key`, e.g. ``[3]``) against `rig`."""
    def sub(k):
        return f"{key}.{k}" if key else k

    d = r.mapping(item, key, required=("at_s", "event"), optional=ALL_KEYS[2:])
    kind = r.choice(d["event"], sub("event"), tuple(KINDS))
    required, optional = KINDS[kind]
    for k in d:
        if k not in ("at_s", "event") + required + optional:
            r.fail(sub(k), f"event {kind} takes no {k} (it takes: {', '.join(required + optional) or 'nothing'})")
    for k in required:
        if d.get(k) is None:
            r.fail(sub(k), f"missing: event {kind} needs {k}")
    channel = None
    if d.get("channel") is not None:
        channel = r.channel(d["channel"], sub("channel"))
        if channel not in mics:
            r.fail(sub("channel"), f"input {channel} is not a mic or the reference of the rig (inputs "
                                   f"{ranges(mics)})")
    offset = None
    if d.get("offset_m") is not None:
        offset = tuple(r.vector(d["offset_m"], sub("offset_m"), "m", length=3))
    celsius = None if d.get("celsius") is None else r.number(d["celsius"], sub("celsius"), "degC", low=-50.0,
                                                              high=60.0)
    hz = over_s = None
    if kind in ("primary_frequency", "primary_off", "primary_on") and rig is not None \
            and rig.channels.primary is not None:
        r.fail(sub("event"), f"the primary is played by anc-audio on output {rig.channels.primary}: its tone is the "
                             f"controller's ({kind} is for a primary the simulator plays)")
    if kind == "primary_frequency":
        top = rig.scene.band_hz[1] if rig is not None and rig.scene is not None else None
        hz = r.number(d["hz"], sub("hz"), "Hz", low=0.0, open_low=True, high=top)
        over_s = r.number(d.get("over_s", 0.0), sub("over_s"), "s", low=0.0)
    return Event(at_s=r.number(d["at_s"], sub("at_s"), "s", low=0.0), kind=kind, channel=channel, hz=hz,
                 over_s=over_s,
                 gain_db=r.number(d.get("gain_db", 30.0), sub("gain_db"), "dB", low=0.0, high=120.0),
                 offset_m=offset, celsius=celsius,
                 noise_dbfs=None if d.get("noise_dbfs") is None else r.number(d["noise_dbfs"], sub("noise_dbfs"),
                                                                             "dB FS", low=-200.0, high=0.0))


def load(path, rig):
    """The events of a YAML file (a list of mappings), checked against `rig`, in time order.

    Raises
    ------
    RigError
        ``FILE: [i].KEY: what is wrong`` on one line.
    """
    from .._schema import Reader, read_yaml

    data = read_yaml(path, "events file")
    r = Reader(str(path))
    if not isinstance(data, list):
        r.fail("", "expected a list of events such as [{at_s: 35, event: dead_mic, channel: 9}]")
    events = [_event(r, item, f"[{i}]", _inputs(rig), rig) for i, item in enumerate(data)]
    return sorted(events, key=lambda e: e.at_s)


def parse_command(line, rig):
    """An event (at time 0) from one command line: ``remove``, ``insert [DX DY DZ]``, ``temperature C``,
    ``fault dead_mic|stuck_mic|clipping|xrun [CHANNEL]``, ``frequency HZ [OVER_S]``, ``primary off|on``,
    ``clear``; None for an empty line.

    Raises
    ------
    RigError
        The line's own words are wrong.
    """
    words = line.split()
    if not words:
        return None
    cmd, rest = words[0], words[1:]
    try:
        if cmd == "remove":
            item = {"event": "remove_body"}
        elif cmd == "insert":
            item = {"event": "insert_body", **({"offset_m": [float(v) for v in rest]} if rest else {})}
        elif cmd == "temperature":
            item = {"event": "temperature", "celsius": float(rest[0])}
        elif cmd == "fault":
            item = {"event": rest[0], **({"channel": int(rest[1])} if len(rest) > 1 else {})}
            if rest[0] not in FAULTS:
                raise RigError(f"fault {rest[0]!r}: expected {', '.join(FAULTS[:-1])} or {FAULTS[-1]}")
        elif cmd == "clear":
            item = {"event": "clear_faults"}
        elif cmd == "frequency":
            item = {"event": "primary_frequency", "hz": float(rest[0]),
                    **({"over_s": float(rest[1])} if len(rest) > 1 else {})}
        elif cmd == "primary":
            if rest[:1] not in (["off"], ["on"]):
                raise ValueError(cmd)
            item = {"event": f"primary_{rest[0]}"}
        else:
            raise RigError(f"unknown command {cmd!r}")
    except (ValueError, IndexError):
        raise RigError(f"{line.strip()}: expected {COMMANDS}") from None
    from .._schema import Reader

    return _event(Reader(line.strip()), {"at_s": 0.0, **item}, "", _inputs(rig), rig)


COMMANDS = (f"remove | insert [DX DY DZ] | temperature C | fault {'|'.join(FAULTS)} [CHANNEL] | frequency HZ "
            "[OVER_S] | primary off|on | clear | quit")


def prepare(events, simulator):
    """Compute, before a stream starts, what an event would compute while it runs (a moved body's scene)."""
    for e in events:
        if e.kind == "insert_body" and e.offset_m is not None and np.any(np.asarray(e.offset_m) != 0):
            simulator.moved_transfer(np.asarray(e.offset_m, float))


def apply(simulator, event):
    """Make the change `event` describes to `simulator`."""
    if event.kind in FAULTS:
        simulator.inject_fault(event.kind, channel=event.channel, gain_db=event.gain_db, noise_dbfs=event.noise_dbfs)
    elif event.kind == "remove_body":
        simulator.remove_body()
    elif event.kind == "insert_body":
        simulator.insert_body(event.offset_m)
    elif event.kind == "temperature":
        simulator.set_temperature(event.celsius)
    elif event.kind == "clear_faults":
        simulator.clear_faults()
    elif event.kind == "primary_frequency":
        tones = np.asarray(simulator.rig.control.frequencies, float)
        simulator.set_primary("tone", tones * (event.hz / tones[0]), level=simulator.primary_level,
                              over_s=event.over_s or 0.0)
    elif event.kind == "primary_off":
        simulator.set_primary("off")
    elif event.kind == "primary_on":
        from .sim_paths import PRIMARY_DRIVE

        simulator.set_primary("tone", level=PRIMARY_DRIVE)
    else:  # pragma: no cover - load and parse_command accept only KINDS
        raise AncError(f"unknown event {event.kind!r}")
