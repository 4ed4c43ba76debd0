"""The command line's parser: every command's arguments and help (the commands themselves: :mod:`anc_audio.cli`)."""

import argparse


SCHEDULER_HELP = ("a dask.distributed scheduler (tcp://host:8786) whose workers compute the frequencies (scene) or "
                  "the cases (study) instead of this machine's cores; its workers need anc-audio installed")


class Parser(argparse.ArgumentParser):
    """argparse with the command line's own error form: one line, ``anc-audio: error: ...``, exit status 1."""

    def error(self, message):
        import sys

        cmd = self.prog.split(" ", 1)[1] + ": " if " " in self.prog else ""
        sys.stderr.write(f"anc-audio: error: {cmd}{message}\n")
        sys.exit(1)


class Formatter(argparse.RawDescriptionHelpFormatter):
    """The description and epilog as written, and each command's help beside its name: argparse counts the
    commands' names two columns short of their indentation, which put 'calibrate' on a line of its own."""

    def add_argument(self, action):
        super().add_argument(action)
        if isinstance(action, argparse._SubParsersAction) and action.choices:
            longest = max(map(len, action.choices))
            self._action_max_length = max(self._action_max_length, self._current_indent + 2 + longest)


def number(unit="", low=None, high=None, open_low=False, integer=False):
    """An argparse type: a finite number (a whole one with `integer`) in [low, high] (low excluded with
    `open_low`), checked as a rig key is, `unit` quoted in the message."""
    u = f" {unit}" if unit else ""

    def parse(text):
        import math

        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a {'whole number' if integer else 'number'}"
                                             f"{' of' + u if u else ''}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{value}{u} is not finite")
        if low is not None and (value < low or (open_low and value == low)):
            raise argparse.ArgumentTypeError(f"{value:g}{u} must be {'above' if open_low else 'at least'} {low:g}{u}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"{value:g}{u} must be at most {high:g}{u}")
        return value

    return parse


_relative = number("relative to the largest singular value", low=0.0, high=1e6)


def _lambda_arg(text):
    from .calibration.identify import LAMBDA_METHODS

    if text in LAMBDA_METHODS:
        return text
    try:
        float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not {', '.join(LAMBDA_METHODS)} or a number") from None
    return _relative(text)


def _taps_arg(text):
    return text if text == "rig" else str(number("taps", low=1, high=4096, integer=True)(text))


def _blocks_arg(text):
    """Block sizes for --blocks: frames, comma-separated, each 1-16384, at least one."""
    frames = number("frames", low=1, high=16384, integer=True)
    parts = [t.strip() for t in text.split(",")]
    if not parts or "" in parts:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of block sizes (frames)")
    out = [frames(t) for t in parts]
    if len(set(out)) != len(out):
        raise argparse.ArgumentTypeError(f"{text!r} names a block size twice")
    return out


def _celsius(text):
    """An air temperature in degC, for --temperature."""
    try:
        t = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of degC") from None
    if not -50.0 <= t <= 60.0:  # (nan fails both)
        raise argparse.ArgumentTypeError(f"{t:g} degC is not an air temperature (-50 to 60)")
    return t


MAX_RUN_S = 1e7  # about 116 days: a run's memory does not grow with its length, its log on disk does


def _run_args(p):
    p.add_argument("--duration", type=number("s", low=0.0, high=MAX_RUN_S, open_low=True), default=40.0, metavar="S",
                   help="seconds in all (default 40)")
    p.add_argument("--before", type=number("s", low=0.0, high=MAX_RUN_S, open_low=True), default=5.0, metavar="S",
                   help="seconds without control first, the reference (default 5)")
    p.add_argument("--after", type=number("s", low=0.0, high=MAX_RUN_S, open_low=True), default=5.0, metavar="S",
                   help="the last seconds of the run, evaluated as converged (default 5)")
    p.add_argument("--step", type=number(low=0.0, open_low=True), default=None,
                   help="FELMS step (default: the rig's control.step)")
    p.add_argument("--fast", action="store_true", help="simulator: as fast as the CPU allows, not paced")
    p.add_argument("--no-display", action="store_true", help="no live table")
    p.add_argument("--out", default="runs", metavar="DIR", help="folder for the log and the figure (default runs)")
    p.add_argument("--events", metavar="FILE", help="simulator: a YAML list of changes during the run, e.g. "
                   "[{at_s: 35, event: dead_mic, channel: 9}, {at_s: 40, event: remove_body}]")
    p.add_argument("--temperature", type=_celsius, default=None, metavar="C",
                   help="the air's temperature now (degC): the calibration's FRFs are warped from the temperature "
                        "they were measured at before the paths are fitted")
    p.add_argument("--json", metavar="FILE", help="write a machine-readable summary")


def _backend_args(p):
    p.add_argument("--backend", choices=("sim", "soundcard"), help="override the rig's backend")
    p.add_argument("--device", help="sound card: override device.name (e.g. anc-sim for sim-jack)")
    p.add_argument("--no-noise", action="store_true", help="simulator: no background or microphone noise")


HELP = """Active control of the noise scattered by a rigid body, with loudspeakers and microphones.

Inner mics near the body measure the total pressure; filters G, identified by `calibrate`, estimate
the scattered noise at the outer mics; `run` drives the loudspeakers so that the estimate goes to zero.
A rig file (YAML) describes the interface's channels, or a simulated rig that replaces it."""

EPILOG = """typical session:
  anc-audio demo                      calibrate and run the bundled simulated rig (paper-config3)
  anc-audio devices                   the sound cards PortAudio sees: channels, default rates
  anc-audio rig new F.yaml --device D --inner 1-8 --outer 9-16 --actuators 1-6 --primary 7
                                      a commented rig file for that card: set its DECIDE lines
  anc-audio check RIG                 validate a rig file (anything a later command would refuse)
  anc-audio probe RIG                 pre-flight: input levels, which inputs hear each output, wiring mismatches
  anc-audio export DIR --sofa F.sofa  a calibration's FRFs and impulse responses for other tools (SOFA, WAV)
  anc-audio calibrate RIG             sweeps with the body in place and removed -> calibrate/NAME/
  anc-audio run RIG                   the controller, live levels; Ctrl+C fades out and stops
  anc-audio study RIG                 what the arrangement can achieve, from the physics alone

RIG is a YAML file or the name of a bundled rig (paper-config1, -2, -3, soundcard-template).
Errors are one line and exit status 1 (--debug: the traceback).
Documentation: docs/index.md and the pages beside it (a site: docs/build), README.md"""


def version():
    """anc-audio's version: the installed distribution's (importlib.metadata), else the package's own."""
    from importlib.metadata import PackageNotFoundError, version as installed

    try:
        return installed("anc-audio")
    except PackageNotFoundError:
        from . import __version__

        return __version__


class _Version(argparse.Action):
    """``--version``: ``anc-audio VERSION`` on standard output, exit status 0 (the version read only then)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"anc-audio {version()}")
        parser.exit()


MAX_CHANNEL = 4096  # a channel list's numbers: more than any interface has


def _channels(text):
    """A channel list as a rig file's: numbers and ranges, comma-separated (``1-8``, ``1-4,7``), 1-based."""
    out = []
    for item in text.split(","):
        lo, sep, hi = item.strip().partition("-")
        lo, hi = lo.strip(), hi.strip() if sep else lo.strip()
        if not (lo.isdigit() and hi.isdigit()) or int(lo) > int(hi):
            raise argparse.ArgumentTypeError(f"{text!r} is not a channel list like 1-8 or 1-4,7")
        if int(lo) < 1:
            raise argparse.ArgumentTypeError(f"{text!r}: channel 0 does not exist: channels are numbered from 1")
        if int(hi) > MAX_CHANNEL:
            raise argparse.ArgumentTypeError(f"{text!r}: channel {int(hi)} is beyond any interface's "
                                             f"(at most {MAX_CHANNEL})")
        out.extend(range(int(lo), int(hi) + 1))
    return tuple(out)


def _channel(text):
    """One channel number, 1-based."""
    numbers = _channels(text)
    if len(numbers) != 1:
        raise argparse.ArgumentTypeError(f"{text!r}: give one channel number")
    return numbers[0]


def _with_debug(add_parser):
    """Every subcommand takes --debug too, so that it works before or after the subcommand's name."""

    def add(*args, **kwargs):
        p = add_parser(*args, **kwargs)
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
        return p

    return add


RIG_NEW_HELP = """Write a commented rig file (backend soundcard) for a sound card, from its channel counts
and default rate as PortAudio reports them, and the channels of each group. Inputs: --inner,
--outer, --reference; outputs: --actuators, --primary. A channel list is given as in a rig file:
numbers and ranges, comma-separated (1-8, 1-4,7), numbered from 1 as printed on the interface, in
the order of the transducers. Every value only you can know (sensitivities, levels, limits, the
latency, the control rate, a scene) is marked DECIDE in the file, with what it is for and its unit.
FILE is never written over."""


def _rig_args(sub, func):
    """`rig` and its actions (`rig new`)."""
    p = sub.add_parser("rig", help="write a rig file for a sound card (rig new)",
                       description="rig files: `rig new FILE --device D ...` writes a commented one for a sound "
                                   "card", formatter_class=Formatter)
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    actions.add_parser = _with_debug(actions.add_parser)
    q = actions.add_parser("new", help="a commented rig file for a sound card",
                           description=RIG_NEW_HELP, formatter_class=Formatter,
                           epilog="example: anc-audio rig new lab.yaml --device Fireface --inner 1-8 --outer 9-16 "
                                  "--actuators 1-6 --primary 7")
    q.add_argument("file", metavar="FILE", help="the rig file to write (its name, without .yaml, is the rig's)")
    q.add_argument("--device", required=True, help="the sound card: a part of its name, as `anc-audio devices` "
                   "lists it, or its index")
    q.add_argument("--inner", type=_channels, required=True, metavar="INPUTS",
                   help="the inner mics' inputs (near the body), e.g. 1-8")
    q.add_argument("--outer", type=_channels, required=True, metavar="INPUTS",
                   help="the outer (error) mics' inputs, e.g. 9-16")
    q.add_argument("--actuators", type=_channels, required=True, metavar="OUTPUTS",
                   help="the control loudspeakers' outputs, e.g. 1-6")
    q.add_argument("--primary", type=_channel, metavar="OUTPUT",
                   help="the primary loudspeaker's output, when anc-audio plays the noise to cancel")
    q.add_argument("--reference", type=_channel, metavar="INPUT",
                   help="instead of --primary: the input carrying the primary's drive (or a reference mic); "
                        "neither: the tone is tracked from the inner mics")
    q.add_argument("--frequency", type=number("Hz", low=10.0, high=20000.0), default=280.0, metavar="HZ",
                   help="the tone to cancel (default 280)")
    q.set_defaults(func=func)


def build_parser(commands):
    """The parser of every command; `commands` maps each name to the function that runs it (args -> exit code)."""
    parser = Parser(prog="anc-audio", description=HELP, epilog=EPILOG, formatter_class=Formatter)
    parser.add_argument("--version", action=_Version, help="print anc-audio's version and exit")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    # not required: `anc-audio` alone prints this help (the command line's main does)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", title="commands (anc-audio COMMAND --help: "
                                "its arguments)")
    sub.add_parser = _with_debug(sub.add_parser)

    p = sub.add_parser("check", help="validate a rig file and print a summary")
    p.add_argument("rig", help="rig file, or the name of a bundled rig")
    p.add_argument("--json", metavar="FILE", help="write a machine-readable summary")
    p.add_argument("--figure", metavar="FILE", help="draw the arrangement (PNG): the body, mics, loudspeakers, primary")
    p.set_defaults(func=commands["check"])

    p = sub.add_parser("scene", help="compute (or reuse) a simulated rig's transfer matrices")
    p.add_argument("rig", help="rig file, or the name of a bundled rig")
    p.add_argument("--cache", metavar="DIR", help="cache folder (default: cache/ beside the rig file, or the user's "
                   "cache where that cannot be written)")
    p.add_argument("--json", metavar="FILE", help="write a machine-readable summary")
    p.add_argument("--scheduler", metavar="ADDRESS", help=SCHEDULER_HELP)
    p.set_defaults(func=commands["scene"])

    p = sub.add_parser("study", help="the paper's numerical study of a rig's arrangement",
                       description="the paper's numerical study: estimation, optimal control, far field")
    p.add_argument("rig", nargs="+", help="rig files or names of bundled rigs (each needs a scene)")
    p.add_argument("--frequency", type=number("Hz", low=0.0, open_low=True), nargs="+", metavar="HZ",
                   help="default: each rig's control tones")
    p.add_argument("--lambda", dest="lam", type=_lambda_arg, default="auto",
                   help="Tikhonov lambda for G: auto (default: calibrate's rule, the larger of what the noise the "
                        "rig's calibration will measure asks for and what cross-validation over the sources does), "
                        "discrepancy, loo, gcv, none or a number relative to the largest singular value")
    p.add_argument("--effort", type=number(low=0.0, open_low=True, high=1e3), default=None,
                   help="effort weighting of the optimal control, relative to s_max(H)^2 (default 1e-6)")
    p.add_argument("--inner-subset", type=number("mics", low=0, integer=True), default=0, metavar="N",
                   help="also estimate from N inner mics spread over the set (the sensors-per-wavelength rule)")
    p.add_argument("--workers", type=number("workers", low=0, high=1024, integer=True), default=0,
                   help="parallel jobs (default: one per core)")
    p.add_argument("--scheduler", metavar="ADDRESS", help=SCHEDULER_HELP)
    p.add_argument("--out", default="runs", metavar="DIR", help="folder for the figures (default: runs)")
    p.add_argument("--json", metavar="FILE", help="write a machine-readable summary")
    p.set_defaults(func=commands["study"])

    p = sub.add_parser("calibrate", help="sweeps with and without the body; identify the paths",
                       description="measure FRFs with and without the body; identify G, H_i and H_p")
    p.add_argument("rig", help="rig file, or the name of a bundled rig")
    p.add_argument("--out", metavar="DIR", help="calibration folder (default: calibrate/NAME)")
    p.add_argument("--stage", choices=("present", "removed", "present_again"),
                   help="measure one stage only (the others are kept from the folder, or measured later; "
                        "present_again: the repeat of calibration.stages [present, removed, present])")
    p.add_argument("--yes", action="store_true", help="answer the prompts (body in place, body removed) for scripts")
    p.add_argument("--lambda", dest="lam", type=_lambda_arg, default=None,
                   help="Tikhonov lambda: auto (the larger of the discrepancy principle's and leave-one-source-out "
                        "cross-validation's), discrepancy, loo, gcv, none or a number "
                        "relative to the largest singular value (default: the rig's calibration.lambda)")
    p.add_argument("--temperature", type=_celsius, default=None, metavar="C",
                   help="the air's temperature now, kept with the calibration for run --temperature (default: "
                        "the rig's calibration.temperature_c, else the simulator's air)")
    _backend_args(p)
    p.add_argument("--json", metavar="FILE", help="write a machine-readable summary")
    p.set_defaults(func=commands["calibrate"])

    p = sub.add_parser("probe", help="pre-flight: levels, wiring, mismatches with the rig",
                       description="pre-flight: every input's level and state, which inputs hear each output "
                                   "(delay, polarity), mismatches with the rig's channel map")
    p.add_argument("rig", help="rig file, or the name of a bundled rig")
    p.add_argument("--yes", action="store_true", help="answer the prompts for scripts")
    p.add_argument("--calibrator", type=number("dB SPL", low=70.0, high=140.0), metavar="DB",
                   help="then read a sound calibrator of DB dB SPL "
                   "(e.g. 94) held on one mic at a time: each mic's sensitivity, for device.mic_sensitivity")
    p.add_argument("--calibrator-hz", type=number("Hz", low=0.0, open_low=True), default=None, metavar="HZ",
                   help="the calibrator's frequency (default 1000)")
    p.add_argument("--calibration", metavar="DIR", help="compare the wiring with what this calibration of the rig "
                   "measured (default: calibrate/NAME where it holds one that matches the rig; else the rig's "
                   "positions)")
    _backend_args(p)
    p.add_argument("--json", metavar="FILE", help="write a machine-readable summary")
    p.set_defaults(func=commands["probe"])

    p = sub.add_parser("identify", help="identify again from stored FRFs, or import (--from)",
                       description="identify again from the FRFs stored in a calibration folder, or build a "
                                   "calibration from another tool's measurements (--from)")
    p.add_argument("folder", nargs="?", help="calibration folder (e.g. calibrate/paper-config3)")
    p.add_argument("--from", dest="source", metavar="FILE", help="measurements made elsewhere: a SOFA file "
                   "(GeneralTF-E or GeneralFIR-E) or a folder of WAV impulse responses with its map.yaml")
    p.add_argument("--rig", help="with --from: the rig the measurements are of")
    p.add_argument("--out", metavar="DIR", help="with --from: the calibration folder (default: calibrate/NAME)")
    p.add_argument("--lambda", dest="lam", type=_lambda_arg, default=None,
                   help="as for calibrate (default: the stored rig's calibration.lambda)")
    p.add_argument("--json", metavar="FILE", help="write a machine-readable summary")
    p.set_defaults(func=commands["identify"])

    p = sub.add_parser("export", help="a calibration's FRFs for other tools (SOFA, WAV)",
                       description="write a calibration's measurements for other tools: SOFA (AES69), WAV "
                                   "impulse responses")
    p.add_argument("folder", help="calibration folder (e.g. calibrate/paper-config3)")
    p.add_argument("--sofa", metavar="FILE", help="FILE (GeneralTF-E: the FRFs) and FILE-ir.sofa (GeneralFIR-E)")
    p.add_argument("--wav", metavar="DIR", help="one multichannel WAV impulse response per stage and source, and "
                   "map.yaml")
    p.set_defaults(func=commands["export"])

    p = sub.add_parser("run", help="run the controller, with live levels",
                       description="run the controller: FELMS on the scattered-error estimate, live levels")
    p.add_argument("rig", help="rig file, or the name of a bundled rig")
    p.add_argument("--calibration", metavar="DIR", help="calibration folder (default: calibrate/NAME)")
    _run_args(p)
    _backend_args(p)
    p.set_defaults(func=commands["run"])

    p = sub.add_parser("demo", help="calibrate and run a rig on the simulator",
                       description="calibrate a rig (paper-config3) on the simulator if needed, run it, show the "
                                   "result")
    p.add_argument("rig", nargs="?", default="paper-config3",
                   help="rig file or bundled rig with a scene (default: paper-config3; also paper-config3-broadband)")
    _run_args(p)
    p.set_defaults(func=commands["demo"])

    p = sub.add_parser("bench", help="how much of one core the controller needs",
                       description="how much of one core the controller needs, rig by rig, and the simulator")
    p.add_argument("rig", nargs="*", default=[],
                   help="rigs to time besides the paper's three configurations (their channel counts, rates, "
                        "block size, update block and precision)")
    p.add_argument("--taps", type=_taps_arg, default="32", metavar="N",
                   help="taps of the paths and the control filters (default 32; 'rig': each rig's own)")
    p.add_argument("--update", type=number("control samples", low=1, high=65536, integer=True), metavar="N",
                   help="override control.update (samples per W update)")
    p.add_argument("--precision", choices=("float64", "float32"), help="override control.precision")
    sizes = p.add_mutually_exclusive_group()
    sizes.add_argument("--block", type=number("frames", low=1, high=16384, integer=True), metavar="FRAMES",
                       help="override device.blocksize")
    sizes.add_argument("--blocks", type=_blocks_arg, metavar="FRAMES,...",
                       help="sweep the block size: every case at each (e.g. 64,128,256,512,1280), a table of "
                            "the core fraction against the block")
    p.add_argument("--figure", metavar="FILE", help="with --blocks: a PNG of the core fraction against the block")
    p.add_argument("--repeats", type=number("repeats", low=1, high=1000, integer=True), default=7,
                   help="timed repeats per case (medians; default 7)")
    p.add_argument("--simulator", default="paper-config3", metavar="RIG",
                   help="rig whose loopback simulator is timed (default paper-config3)")
    p.add_argument("--no-simulator", action="store_true", help="skip the simulator")
    p.add_argument("--json", metavar="FILE", help="write a machine-readable summary")
    p.set_defaults(func=commands["bench"])

    p = sub.add_parser("devices", help="the audio devices PortAudio sees: channels, rates",
                       description="list the audio devices PortAudio sees, with channels and rates")
    p.add_argument("--json", metavar="FILE", help="write a machine-readable summary")
    p.set_defaults(func=commands["devices"])

    _rig_args(sub, commands["rig"])

    p = sub.add_parser("sim-jack", help="a rig's simulator as a JACK client: a sound card",
                       description="run a rig's simulator as a JACK client: a virtual sound card")
    p.add_argument("rig", help="rig file, or the name of a bundled rig (needs a scene)")
    p.add_argument("--name", default="anc-sim", help="JACK client and device name (default: anc-sim)")
    p.add_argument("--no-noise", action="store_true", help="no background or microphone noise")
    p.add_argument("--duration", type=number("s", low=0.0, high=MAX_RUN_S), default=0.0, metavar="S",
                   help="stop after S seconds (default: "
                   "run until Ctrl+C)")
    p.set_defaults(func=commands["sim-jack"])
    return parser
