"""``anc-audio rig new``: a commented rig file for a sound card, from what PortAudio reports of it.

:func:`rig_text` builds the file's text from a device's description (a dict as
:func:`anc_audio.backends.soundcard.list_devices` gives: ``name``, ``inputs``,
``outputs``, ``default_samplerate_hz``) and the channel selections, without any
audio: tests give it a made-up device. :func:`query_device` asks PortAudio for
the device, :func:`check_file` and :func:`write` refuse a file that exists and
write the new one whole (a temporary file beside it, loaded with
:func:`anc_audio.rig.load`, then linked to its name: never over another file).
Every refusal is one line, naming the option: ``--outer: channel 17 does not
exist on 'NAME' (8 inputs, 8 outputs)``.

Every key of the file that only its user can know (sensitivities, levels,
limits, the latency, the control rate, a scene's positions) is marked with a
``# DECIDE:`` comment saying what it is for and its unit.
"""

import contextlib
import json
import os
import re
import secrets
import textwrap
from pathlib import Path

from .errors import AncError, DeviceError, RigError

# Control rates tried in turn, each also doubled: the one that divides the device's rate is taken (the rig
# requires control.rate_hz to divide device.samplerate_hz). 1200 Hz: the paper's (48 kHz / 40, and 96, 192
# kHz); 1000 Hz: 8, 16, 32 kHz; 1050 Hz: 44.1 kHz / 42 (and 22.05, 88.2 kHz).
CONTROL_RATES_HZ = (1200, 1000, 1050)
TONE_FRACTION = 0.3  # the tone at most this fraction of the control rate: within the pass band (0.4 x it) with a
# margin (the paper: 280 Hz at 1200 Hz, 0.23)
DEFAULT_RATE_HZ = 48000  # the device's rate where PortAudio's default is not one a rig file takes
DEVICES_LISTED = 8  # an unknown device's message lists at most this many of the devices there are


DECIDE = "# DECIDE:"  # the mark above a key of the file that only its user can set
_KEY = re.compile(r"^( *)(# )?([A-Za-z_][\w-]*):(?:\s|$)")


def undecided(text):
    """The keys of a rig file's text still marked DECIDE, as dotted paths (``device.latency``); a key whose
    line is commented out (the optional scene) is named with ``(commented out)``. What `check` lists."""
    out, stack, pending = [], [], False
    for line in text.splitlines():
        stripped = line.strip()
        if stripped.startswith(DECIDE):
            pending = True
            continue
        m = _KEY.match(line)
        if m is None:
            continue  # a DECIDE comment's continuation, a comment, a list item or a blank line
        indent, commented, key = len(m.group(1)), m.group(2), m.group(3)
        if commented:  # a commented-out key: named where it would be, the keys around it unchanged
            path = ".".join([k for i, k in stack if i < indent] + [key])
        else:
            while stack and stack[-1][0] >= indent:
                stack.pop()
            path = ".".join([k for _, k in stack] + [key])
            stack.append((indent, key))
        if pending:
            out.append(path + (" (commented out)" if commented else ""))
            pending = False
    return out


def _quote(text):
    """`text` as a YAML scalar on one line (a JSON string is a YAML double-quoted one)."""
    return json.dumps(str(text), ensure_ascii=False)


def _said(text):
    """`text` for a comment or a one-line message: on one line."""
    return " ".join(str(text).split())


def _items(channels):
    """Channels as a rig file lists them, in their order: runs of consecutive ones as 'a-b' ranges."""
    runs = []
    for c in channels:
        if runs and c == runs[-1][1] + 1:
            runs[-1][1] = c
        else:
            runs.append([c, c])
    return "[" + ", ".join(str(a) if a == b else f'"{a}-{b}"' for a, b in runs) + "]"


def _listed(channels):
    """1-8, 10 (a comment's or a message's channel list)."""
    return _items(channels)[1:-1].replace('"', "")


def control_rate(samplerate_hz, frequency_hz):
    """The control rate for a tone on a device rate: the first of CONTROL_RATES_HZ (or twice, four times ...
    it) that divides the device's rate and holds the tone within TONE_FRACTION of it; else the whole-number
    divisor of the device's rate nearest above max(1000 Hz, the least that holds it); None where none does."""
    need = frequency_hz / TONE_FRACTION
    for base in CONTROL_RATES_HZ:
        rate = base
        while rate <= samplerate_hz:
            if rate >= need and samplerate_hz % rate == 0:
                return rate
            rate *= 2
    rates = [samplerate_hz // k for k in range(1, samplerate_hz // 100 + 1)
             if samplerate_hz % k == 0 and samplerate_hz // k >= need]
    return min(rates, key=lambda r: (r < 1000, abs(r - max(need, 1000)))) if rates else None


def _rate_text(device):
    """PortAudio's default rate of the device, as a message says it."""
    rate = device.get("default_samplerate_hz")
    return f"{rate:g}" if isinstance(rate, (int, float)) else _said(rate)


def _device_rate(device):
    """The device's default rate, if a rig file takes it (a whole number of Hz, 8 to 384 kHz), else None."""
    rate = device.get("default_samplerate_hz")
    try:
        rate = float(rate)
    except (TypeError, ValueError):
        return None
    return int(rate) if rate.is_integer() and 8000 <= rate <= 384000 else None


def _check_channels(device, groups):
    """Refuse a channel the device lacks, given twice, or in two groups of one kind (inputs, outputs)."""
    counts = f"({device['inputs']} inputs, {device['outputs']} outputs)"
    for kind, count, names in (("input", device["inputs"], ("inner", "outer", "reference")),
                               ("output", device["outputs"], ("actuators", "primary"))):
        seen = {}
        for group in names:
            for c in groups[group]:
                if c > count:
                    raise RigError(f"--{group}: channel {c} does not exist on {_said(device['name'])!r} {counts}")
                if c in seen:
                    if seen[c] == group:
                        raise RigError(f"--{group}: {kind} channel {c} is given twice")
                    raise RigError(f"--{group}: {kind} channel {c} is also in --{seen[c]}: an {kind} belongs to "
                                   f"one of {', '.join('--' + n for n in names)}")
                seen[c] = group


def rig_text(device, name, inner, outer, actuators, primary=None, reference=None, frequency_hz=280.0,
             device_arg=None):
    """The text of a commented sound-card rig file.

    Parameters
    ----------
    device : dict
        ``name``, ``inputs``, ``outputs``, ``default_samplerate_hz`` (and optionally ``hostapi``,
        ``output_name`` where PortAudio's outputs are another device's), as :func:`query_device` gives.
    name : str
        The rig's name (the file's stem).
    inner, outer, actuators : sequence of int
        1-based input (inner, outer) and output (actuators) channels, in the order of their transducers.
    primary, reference : int, optional
        The primary's output, the reference's input, or both (the primary's drive looped back to an input,
        as the bundled rigs do: the reference then carries the latency of the converters too).
    frequency_hz : float
        The tone to cancel.
    device_arg : str, optional
        What the user named the device by (``device.name``): a substring, or an index (all digits: the
        file then names the device by its full name, as indices change when devices come and go).

    Raises
    ------
    AncError
        One line naming the option: a channel the device lacks, one given twice or in two groups,
        a tone no control rate of the device's holds.
    """
    inner, outer, actuators = tuple(inner), tuple(outer), tuple(actuators)
    _check_channels(device, {"inner": inner, "outer": outer, "actuators": actuators,
                             "primary": () if primary is None else (primary,),
                             "reference": () if reference is None else (reference,)})
    dev_name = _said(device["name"])
    n_in, n_out = device["inputs"], device["outputs"]
    rate = _device_rate(device)
    if rate is None:
        rate_line = ["  # DECIDE: the device's rate (Hz): PortAudio reports "
                     f"{_rate_text(device)} Hz as its default, not a rate a rig file",
                     f"  #   takes (a whole number of Hz, 8000 to 384000): {DEFAULT_RATE_HZ} Hz assumed",
                     f"  samplerate_hz: {DEFAULT_RATE_HZ}"]
        rate = DEFAULT_RATE_HZ
    else:
        rate_line = [f"  samplerate_hz: {rate}  # Hz: the device's default rate, as PortAudio reports it"]
    ctl = control_rate(rate, frequency_hz)
    if ctl is None:
        raise RigError(f"--frequency {frequency_hz:g} Hz: no control rate that divides the device's {rate} Hz holds "
                       f"it (the tone at most {TONE_FRACTION:g} x the control rate): give a lower tone")
    band = (min(40.0, frequency_hz / 2), min(max(600.0, 2 * frequency_hz), round(0.35 * rate)))
    key = device["name"] if device_arg is None else device_arg
    by_index = isinstance(key, int) or str(key).strip().isdigit()
    api = f" ({_said(device['hostapi'])})" if device.get("hostapi") else ""
    other = device.get("output_name")
    other = f"; its outputs are those of {_said(other)!r}" if other and other != device["name"] else ""
    f = f"{frequency_hz:.10g}"
    used = [f"inputs {_listed(inner)}: {len(inner)} inner mics", f"inputs {_listed(outer)}: {len(outer)} outer mics",
            f"outputs {_listed(actuators)}: {len(actuators)} loudspeakers"]
    used += [f"output {primary}: the primary"] * (primary is not None)
    used += [f"input {reference}: the reference"] * (reference is not None)

    def decide(*lines):
        """A DECIDE comment above a key: what it is for, its unit."""
        return [f"  {DECIDE + ' ' if i == 0 else '#   '}{line}" for i, line in enumerate(lines)]

    out = [
        f"# A rig for the sound card {dev_name!r}{api}: {n_in} input and {n_out} output channels, default",
        f"# rate {_rate_text(device)} Hz, as PortAudio reports them{other}. Written by "
        "`anc-audio rig new`.",
        "#",
        "# It loads as it is, but each value marked DECIDE is yours to set: what it is for and its unit are",
        f"# said above it. Next: `anc-audio check {name}.yaml`, then `anc-audio probe` (levels, wiring), then",
        "# `anc-audio calibrate`. Channels are numbered from 1, as printed on the interface; inputs and",
        "# outputs are numbered apart.",
        f"name: {_quote(name)}  # the file's name: calibrate/{name}/ and runs/{name}-... are the rig's folders",
        "description: >-",
        *textwrap.wrap(", ".join(used) + f", on {dev_name}", 100, initial_indent="  ", subsequent_indent="  "),
        "backend: soundcard",
        "device:",
    ]
    if by_index:
        out += decide("the device, by a part of its name that stays when devices come and go: you named it by",
                      "its index, which changes then; a substring of the name as `anc-audio devices` lists it")
        out.append(f"  name: {_quote(device['name'])}")
    else:
        out.append(f"  name: {_quote(key)}  # a substring of the device's name, as `anc-audio devices` lists it")
    out += rate_line
    out += decide("frames per callback: a larger block drops fewer blocks on a busy machine, and adds",
                  "latency")
    out.append("  blocksize: 256")
    out += decide("PortAudio's suggested latency: low, high, or seconds (s); low: the least the device allows.",
                  "`anc-audio probe` measures the round trip it gives; raise it where a stream drops blocks")
    out.append("  latency: low")
    out += [f"  inputs: {n_in}  # the device's input channels: the stream opens them all",
            f"  outputs: {n_out}  # the device's output channels"]
    out += decide("the input voltage, peak, that reads full scale (V; the interface's manual, at the gain set):",
                  "only needed to give mic_sensitivity in mV/Pa or V/Pa")
    out.append("  full_scale_v: null")
    out += decide("each mic's sensitivity: the level (dBFS) that 94 dB SPL reads, e.g. -26, or \"12.5 mV/Pa\"",
                  "(with full_scale_v); one value for every mic, or a mapping {input: value, ...}.",
                  "`anc-audio probe FILE --calibrator 94` measures it with a sound calibrator; null: levels",
                  "in dBFS only")
    out.append("  mic_sensitivity: null")
    out += ["channels:",
            f"  inner: {_items(inner)}  # inputs: mics near the body (the total pressure)",
            f"  outer: {_items(outer)}  # inputs: error mics (for calibration and evaluation)",
            f"  actuators: {_items(actuators)}  # outputs: the control loudspeakers"]
    if primary is not None:
        out.append(f"  primary: {primary}  # output: the primary loudspeaker, played by anc-audio" + (
            "; the reference is its drive" if reference is None else ""))
    if reference is not None:
        out.append(f"  reference: {reference}  # input: the reference (see control.reference)" + (
            f"; with output {primary}: its drive, looped back" if primary is not None else ""))
    factor = rate // ctl
    out += ["control:", f"  frequency_hz: {f}  # Hz: the tone to cancel"]
    out += decide(f"the control rate (Hz): the controller runs at samplerate_hz / {factor} = {ctl} Hz; it must",
                  f"divide samplerate_hz, and hold the tone in its pass band (0.4 x it): {f} Hz is",
                  f"{frequency_hz / ctl:.2g} x {ctl} Hz (the paper: 280 Hz at 1200 Hz). Higher: shorter delays, "
                  "more CPU",
                  "(`anc-audio bench FILE` times it)")
    out += [f"  rate_hz: {ctl}",
            "  taps: 6  # taps of the control filters W and of the fitted paths",
            "  step: auto  # the FELMS step: auto (a tenth of the stability limit), or a number"]
    if primary is None and reference is None:
        out += ["  # no primary output and no reference input: the tone is tracked from the inner mics (a",
                "  # machine's hum); with the primary's drive on an input, give channels.reference, remove this",
                "  reference: internal"]
    elif reference is not None:
        out += decide(f"what input {reference} carries: tonal: the primary's electric drive, looped back from",
                      "where it is generated; acoustic: a mic that hears the primary (the loudspeakers' feedback",
                      "into it is then removed)")
        out.append("  reference: tonal")
    if primary is not None:
        out += decide(f"the peak of the drive anc-audio plays on output {primary}, the primary (full scale, 0 to "
                      "1]: how",
                      "loud the noise to cancel is")
        out.append("  primary_level: 0.5")
    out += ["calibration:", f"  band_hz: [{band[0]:g}, {band[1]:g}]  # Hz: the band the sweeps measure, around the "
                            "tone"]
    out += decide("the RMS level of each sweep (dBFS, -80 to -3): loud enough for every mic to hear it 10 dB",
                  "over the room's noise (snr_min_db), not so loud that a loudspeaker distorts; `anc-audio",
                  "probe` shows the levels")
    out += ["  level_dbfs: -12", "  sweep_s: 2.0  # s, each sweep"]
    out += decide("the air's temperature while measuring (degC), for `run --temperature` later; null: not known")
    out += ["  temperature_c: null", "safety:"]
    out += decide("the largest sample any output may play (full scale = 1): what the amplifiers and",
                  "loudspeakers take at the gain they are set to; every drive is held under it, always")
    out.append("  output_limit: 0.5")
    out += decide("the seconds (s) over which the outputs ramp in, and fade out at a stop or Ctrl+C")
    out.append("  ramp_s: 1.0")
    out += [
        "# DECIDE: a scene, for `anc-audio study FILE` on this arrangement before it is built (optional on",
        "#   hardware): the body, and where each mic and loudspeaker is (m), one position per channel in the",
        "#   channels' order. Uncomment it and give yours (points [x, y, z] in m, or arc, contour, lattice):",
        "# scene:",
        "#   body: {shape: box, size: [1.0, 0.6, 0.4]}  # m; or {shape: sphere, radius: 0.3}",
        f"#   inner: {{contour: {{offset: 0.03, count: {len(inner)}}}}}  # m from the body",
        f"#   outer: {{contour: {{offset: 0.5, count: {len(outer)}}}}}",
        f"#   actuators: {{contour: {{offset: 0.15, count: {len(actuators)}}}}}",
        "#   primary: {point: [5.0, 0.0, 0.0]}  # m: a point source, or {plane_wave: {from_azimuth_deg: 0}}",
    ]
    return "\n".join(out) + "\n"


def check_file(path):
    """The rig's name for the file `path` (its stem), refused in one line where the file exists, the name
    is not a rig's, or the folder cannot take it."""
    from .files import check_destination
    from .rig import NAME_PATTERN

    path = Path(path)
    if path.exists() or path.is_symlink():
        raise _exists(path)
    name = path.stem
    if not NAME_PATTERN.fullmatch(name) or name in (".", ".."):
        raise AncError(f"{path}: the rig's name is the file's, {name!r}: letters, digits and . _ - only (it names "
                       "its calibration folder): give another file name")
    check_destination(path, what="rig file", file=True)
    return name


def write(path, text):
    """Write the rig file `path` whole, never over another file; returns the rig it holds (loaded from the
    temporary file before it takes its name: what is written loads)."""
    from .files import describe
    from .rig import load

    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}-{secrets.token_hex(3)}{path.suffix}")
    try:
        tmp.write_text(text, encoding="utf-8")
        try:
            rig = load(tmp)
        except RigError as exc:
            raise RigError(f"the rig file rig new built does not load (a bug of anc-audio's: please report it): "
                           f"{exc}") from None
        try:
            os.link(tmp, path)  # a link, not a rename: never over a file that appeared meanwhile
        except FileExistsError:
            raise _exists(path) from None
        except OSError:  # a file system without links
            if path.exists():
                raise _exists(path) from None
            os.replace(tmp, path)
    except OSError as exc:
        raise AncError(f"{path}: cannot write the rig file: {describe(exc)}") from None
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()
    return rig


def _exists(path):
    return AncError(f"{path}: exists: rig new never writes over a file: give another name, or move it away")


def _brief(devices):
    """Up to DEVICES_LISTED devices on one line: index, name, channels."""
    if not devices:
        return "PortAudio sees no devices: is the interface connected, or its JACK server running?"
    shown = "; ".join(f"{d['index']} {_said(d['name'])!r} ({d['inputs']} in, {d['outputs']} out)"
                      for d in devices[:DEVICES_LISTED])
    more = f"; {len(devices) - DEVICES_LISTED} more: anc-audio devices" if len(devices) > DEVICES_LISTED else ""
    return f"devices: {shown}{more}"


def query_device(name):
    """The device `name` (a substring of its name, or its index: all digits) as PortAudio reports it:
    ``index``, ``name``, ``hostapi``, ``inputs``, ``outputs``, ``default_samplerate_hz`` (and
    ``output_name`` where its outputs are another device's, as on Windows' MME). It is matched as the
    sound-card backend matches ``device.name``: its inputs and its outputs each by that name.

    Raises
    ------
    DeviceError
        No device of that name (the devices there are listed), or several.
    """
    from .backends.soundcard import list_devices, sounddevice

    devices = list_devices(refresh=True)  # a device plugged in, or a JACK client started, after PortAudio
    sd = sounddevice()
    key = int(name) if str(name).strip().isdigit() else name
    found = {}
    for kind in ("input", "output"):
        try:
            found[kind] = sd.query_devices(key, kind)
        except ValueError as exc:
            if "Multiple" in str(exc):
                matches = [d for d in devices if str(name).lower() in d["name"].lower()]
                raise DeviceError(f"--device {name!r}: several devices match: give more of the name, or the "
                                  f"index ({_brief(matches or devices)})") from None
            found[kind] = None
        except sd.PortAudioError:
            found[kind] = None  # an index beyond the list
    inp, out = found["input"], found["output"]
    if inp is None and out is None:
        raise DeviceError(f"--device {name!r}: no such device ({_brief(devices)})")
    base = inp if inp is not None else out
    info = {"index": base["index"], "name": base["name"], "hostapi": sd.query_hostapis(base["hostapi"])["name"],
            "inputs": inp["max_input_channels"] if inp is not None else 0,
            "outputs": out["max_output_channels"] if out is not None else 0,
            "default_samplerate_hz": base["default_samplerate"]}
    if inp is not None and out is not None and out["index"] != inp["index"]:
        info["output_name"] = out["name"]
    return info
