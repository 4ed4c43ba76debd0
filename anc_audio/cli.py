"""The ``anc-audio`` command: one small function per subcommand.

Every :class:`~anc_audio.errors.AncError` becomes ``anc-audio: error: ...`` on
one line and exit status 1; ``--debug`` shows the traceback instead.
"""

import argparse
import contextlib
import json
import os
import sys
from pathlib import Path

from . import __version__
from .errors import AncError, RigError

def resolve_rig(name):
    """Path of a rig given as a file or as the name of a rig in ``rigs/``."""
    p = Path(name)
    if p.is_file():
        return p
    from .bundled import rigs_dir

    for folder in (Path.cwd() / "rigs", rigs_dir()):
        cand = folder / f"{name}.yaml"
        if cand.is_file():
            return cand
    known = sorted(x.stem for x in rigs_dir().glob("*.yaml"))
    raise RigError(f"{name}: no such rig file, and no bundled rig of that name (bundled: {', '.join(known)})")


def load_rig(name):
    """Load and validate a rig, and check what its simulator would refuse (``check`` refuses it all)."""
    from . import rig

    r = rig.load(resolve_rig(name))
    if r.scene is not None:
        from .backends.simulator import converters

        converters(r)
    return r


def write_json(path, data):
    """Write a JSON summary atomically."""
    if not path:
        return
    from .files import describe, plain, write_text_atomic

    try:
        write_text_atomic(path, json.dumps(plain(data), indent=2) + "\n")
    except OSError as exc:
        raise AncError(f"{path}: cannot write the --json file: {describe(exc)}") from None


def cmd_check(args):
    from .report import check_summary, print_check

    r = load_rig(args.rig)
    summary = check_summary(r)
    print_check(r, summary)
    write_json(args.json, summary)
    return 0


def cmd_scene(args):
    from .acoustics import scene
    from .report import progress_bar

    r = load_rig(args.rig)
    spec = scene.spec_from_rig(r)
    freqs = scene.frequency_grid(r.scene.band_hz, r.scene.frequency_step_hz)
    cache_dir = Path(args.cache) if args.cache else scene.default_cache_dir(r)
    tr = scene.cached(spec, freqs, cache_dir, r.name)
    if tr is None:
        with _scheduler(args.scheduler) as executor, progress_bar(f"scene {r.name}", len(freqs)) as advance:
            tr = scene.load_or_compute(spec, freqs, cache_dir, r.name, executor=executor, progress=advance)
    summary = {
        "name": r.name,
        "solver": spec.solver,
        "frequencies": len(freqs),
        "frequency_hz": [float(freqs[0]), float(freqs[-1])],
        "elements": [int(tr.elements.min()), int(tr.elements.max())],
        "receivers": len(spec.receivers),
        "sources": len(spec.sources),
        "seconds": round(tr.seconds, 3),
        "from_cache": tr.from_cache,
        "cache_path": tr.cache_path,
    }
    print(f"{r.name}: {summary['frequencies']} frequencies {freqs[0]:g}-{freqs[-1]:g} Hz, solver {spec.solver}, "
          f"elements {summary['elements'][0]}-{summary['elements'][1]}, "
          f"{'read from cache' if tr.from_cache else f'computed in {tr.seconds:.1f} s'}: {tr.cache_path}")
    write_json(args.json, summary)
    return 0


@contextlib.contextmanager
def _scheduler(address):
    """An executor on the dask.distributed cluster whose scheduler is at `address` (None: none, the
    command's own), closed on the way out."""
    if not address:
        yield None
        return
    try:
        from distributed import Client
    except ImportError:
        raise AncError("--scheduler needs dask.distributed, the extra 'dask': pip install 'anc-audio[dask]'") from None
    try:
        from distributed.comm import parse_address
        from distributed.comm.addressing import parse_host_port

        scheme, where = parse_address(address)
        if scheme in ("tcp", "tls", "ws", "wss"):
            parse_host_port(where)  # before a Client: a half-built one stalls the exit for its own timeout
        client = Client(address, timeout=5, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise AncError(f"--scheduler {address}: no dask scheduler answers there ({type(exc).__name__}: {exc})") \
            from None
    try:
        yield client.get_executor()
    finally:
        client.close()


SCHEDULER_HELP = ("a dask.distributed scheduler (tcp://host:8786) whose workers compute the frequencies (scene) or "
                  "the cases (study) instead of this machine's cores; its workers need anc-audio installed")


def _lambda_arg(text):
    if text in ("none", "gcv", "auto"):
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not auto, none, gcv or a number") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value:g} must not be negative")
    return value


def cmd_study(args):
    from . import study
    from .figures import study_figure
    from .report import print_study, study_json

    rigs = [load_rig(name) for name in args.rig]
    for r in rigs:
        if r.scene is None:
            raise RigError(f"{r.path}: scene: the study needs a scene (body, positions, primary)")
        if args.inner_subset and not 0 < args.inner_subset < len(r.scene.inner):
            raise RigError(f"{r.path}: --inner-subset {args.inner_subset} must be between 1 and "
                           f"{len(r.scene.inner) - 1} (the rig has {len(r.scene.inner)} inner mics)")
    effort = study.DEFAULT_EFFORT if args.effort is None else args.effort
    cases = [study.Case(r, f, lam=args.lam, effort=effort, inner_subset=args.inner_subset)
             for r in rigs for f in (args.frequency or r.control.frequencies)]
    workers = min(len(cases), args.workers or os.cpu_count() or 1)
    if args.scheduler:
        with _scheduler(args.scheduler) as executor:
            results = study.run(cases, executor)
    elif workers > 1:
        from .acoustics.scene import process_pool

        with process_pool(workers) as pool:
            results = study.run(cases, pool)
    else:
        results = study.run(cases)
    out = Path(args.out)
    for res in results:
        res["figure"] = str(study_figure(res, out / f"study-{res['name']}-{res['frequency_hz']:g}Hz.png"))
    print_study(results)
    write_json(args.json, study_json(results))
    return 0


def _backend(args, r, **sim_kwargs):
    from .backends import open_backend

    kind = args.backend or r.backend
    if kind == "sim":
        return open_backend(r, backend="sim", noise=not args.no_noise, **sim_kwargs)
    return open_backend(r, backend="soundcard", device=args.device)


def cmd_calibrate(args):
    import time

    from .calibration import calibrate
    from .report import print_calibration, take_progress

    r = load_rig(args.rig)
    out = Path(args.out) if args.out else Path("calibrate") / r.name
    backend = _backend(args, r)
    t0 = time.perf_counter()

    prompt = _prompter(args)
    with take_progress() as progress:
        cal = calibrate(r, backend, out, stage=args.stage, lam=args.lam, prompt=prompt, progress=progress,
                        temperature_c=args.temperature)
    if cal is None:
        print(f"stage {args.stage} measured and kept in {out}; measure the other stage to complete the calibration")
        return 0
    summary = {**cal.summary(), "folder": str(out), "command_wall_seconds": round(time.perf_counter() - t0, 3)}
    print_calibration(summary)
    write_json(args.json, summary)
    return 0


def _prompter(args):
    """``prompt(message)`` for the user's hands on hardware: the answer typed, or None with --yes; a closed
    standard input (a script without --yes) is a one-line error, not a traceback."""
    def prompt(message):
        if args.yes:
            print(f"{message}: --yes, going on")
            return None
        try:
            return input(f"{message} ")
        except EOFError:
            raise AncError("no answer on standard input (it is closed): give --yes to go on without asking") from None

    return prompt


def _check_calibrator(args, r):
    """A calibrator's level and frequency, refused before any take when no calibrator gives them."""
    import math

    if args.calibrator is None:
        if args.calibrator_hz is not None:
            raise AncError("--calibrator-hz: give --calibrator DB too (the calibrator's level)")
        return
    if not (math.isfinite(args.calibrator) and 70.0 <= args.calibrator <= 140.0):
        raise AncError(f"--calibrator {args.calibrator:g}: a sound calibrator's level is 70 to 140 dB SPL (94 or 114 "
                       "as a rule)")
    hz = 1000.0 if args.calibrator_hz is None else args.calibrator_hz
    nyquist = r.device.samplerate_hz / 2
    if not (math.isfinite(hz) and 0 < hz < 0.9 * nyquist):
        raise AncError(f"--calibrator-hz {hz:g}: must be above 0 and below {0.9 * nyquist:g} Hz (0.9 x the "
                       "device's Nyquist frequency)")
    args.calibrator_hz = hz


def _probe_calibration(args, r):
    """The calibration the probe compares the wiring with: --calibration DIR (refused if it does not match the
    rig), else calibrate/NAME where it holds one that matches; None: the rig's scene."""
    from .calibration import store
    from .errors import CalibrationError

    if args.calibration:
        return store.load(args.calibration, r)
    folder = Path("calibrate") / r.name
    if (folder / "calibration.yaml").is_file():
        try:
            cal = store.load(folder, r)
        except CalibrationError as exc:
            print(f"not comparing with {folder}: {exc}")
            return None
        print(f"comparing the wiring with the calibration in {folder}")
        return cal
    return None


def cmd_probe(args):
    from .probe import probe
    from .report import print_probe, progress_bar

    r = load_rig(args.rig)
    _check_calibrator(args, r)
    cal = _probe_calibration(args, r)
    backend = _backend(args, r)
    prompt = _prompter(args)
    with progress_bar("probe", 1) as bar:
        summary = probe(r, backend, prompt=prompt, progress=lambda done, total, _: bar(done, total), calibration=cal,
                        calibrator_db=args.calibrator,
                        calibrator_hz=args.calibrator_hz)
    print_probe(summary)
    write_json(args.json, summary)
    problems = len(summary["mismatches"]) + len(summary["faults"])
    if problems:
        raise AncError(f"probe: {len(summary['mismatches'])} wiring mismatch(es) and {len(summary['faults'])} "
                       "input fault(s), listed above: fix them (or the rig file) before calibrating")
    return 0


def cmd_export(args):
    from .calibration.exchange import export

    if args.sofa is None and args.wav is None:
        raise AncError("export: give --sofa FILE, --wav DIR or both")
    for path in export(args.folder, sofa=args.sofa, wav=args.wav):
        print(f"wrote {path}")
    return 0


def cmd_identify(args):
    from .calibration import identify_folder, identify_from
    from .report import print_calibration

    if args.source is not None:
        if args.rig is None or args.folder is not None:
            raise AncError("identify --from FILE needs --rig RIG (and --out DIR, not a folder to identify again)")
        r = load_rig(args.rig)
        folder = Path(args.out) if args.out else Path("calibrate") / r.name
        cal = identify_from(args.source, r, folder, lam=args.lam)
    else:
        if args.folder is None or args.rig is not None or args.out is not None:
            raise AncError("identify FOLDER identifies a calibration folder again; --rig and --out go with --from")
        folder = args.folder
        cal = identify_folder(folder, lam=args.lam)
    summary = {**cal.summary(), "folder": str(folder)}
    print_calibration(summary)
    write_json(args.json, summary)
    return 0


def _run_folder(args, r):
    import time

    return Path(args.out) / f"{r.name}-{time.strftime('%Y%m%d-%H%M%S')}"


def _events(args, r):
    """The --events file's changes, read and checked once (before any calibration or stream)."""
    if not args.events:
        return []
    if not hasattr(args, "loaded_events"):
        from .backends.events import load

        args.loaded_events = load(args.events, r)
    return args.loaded_events


def _run(args, r, cal, backend):
    from . import monitor
    from .errors import ControlError
    from .files import check_destination
    from .report import print_run

    out = _run_folder(args, r)
    check_destination(out, 8 << 20, "run folder", ControlError)  # before the run, not after it
    if args.temperature is not None:
        from .calibration.paths import at_temperature

        from .rig import speed_of_sound

        measured = cal.temperature_c
        cal = at_temperature(cal, args.temperature)
        print(f"calibration warped from {measured:g} to {args.temperature:g} degC (speed of sound "
              f"{speed_of_sound(measured):.1f} -> {speed_of_sound(args.temperature):.1f} m/s)")
    result = monitor.run(r, backend, cal, duration_s=args.duration, before_s=args.before, after_s=args.after,
                         step=args.step,
                         display=not args.no_display, out_dir=out, events=_events(args, r))
    print_run(result.summary)
    write_json(args.json, result.summary)
    if result.exit_code == monitor.EXIT_DIVERGED:
        print(f"anc-audio: the controller diverged ({result.summary['reason']}): output faded, W reset",
              file=sys.stderr)
    stopped = result.summary.get("stopped_by")
    if stopped:
        print(f"anc-audio: {stopped['signal']} at {stopped['at_s']:.1f} s: the loudspeakers faded out, then the "
              "stream closed", file=sys.stderr)
    if result.records_error:
        raise ControlError(f"{result.records_error} (the summary above{' and --json' if args.json else ''} "
                           "are complete)")
    return result.exit_code


def cmd_run(args):
    from .calibration import store

    r = load_rig(args.rig)
    _events(args, r)
    folder = Path(args.calibration) if args.calibration else Path("calibrate") / r.name
    cal = store.load(folder, r)  # refuse a mismatched calibration before opening any device
    backend = _backend(args, r, paced=not args.fast)
    store.check_backend(cal, backend)
    return _run(args, r, cal, backend)


def cmd_demo(args):
    from .calibration import calibrate, store
    from .errors import CalibrationError
    from .report import print_calibration, take_progress

    r = load_rig(args.rig)
    if r.scene is None:
        raise RigError(f"{r.path}: demo runs on the simulator, and this rig has no scene")
    _events(args, r)
    folder = Path("calibrate") / r.name
    args.backend, args.device, args.no_noise = "sim", None, False
    backend = _backend(args, r, paced=not args.fast)
    try:
        cal = store.load(folder, r, backend)
        print(f"calibration: {folder} (delete it to measure again)")
    except CalibrationError as exc:
        print(f"calibrating first ({exc})")
        backend.paced = False  # takes as fast as the CPU allows; the run itself keeps to the clock
        with take_progress() as progress:
            cal = calibrate(r, backend, folder, progress=progress)
        backend.paced = not args.fast
        print_calibration({**cal.summary(), "folder": str(folder)})
    return _run(args, r, cal, backend)


def cmd_bench(args):
    from . import bench
    from .report import print_bench

    names = list(args.rig) + [n for n in bench.PAPER_RIGS if n not in args.rig]
    rigs = [load_rig(n) for n in names]
    sim_rig = None if args.no_simulator else load_rig(args.simulator)
    res = bench.run(rigs, taps=None if args.taps == "rig" else int(args.taps), update=args.update,
                    precision=args.precision, blocksize=args.block, repeats=args.repeats, simulator_rig=sim_rig,
                    progress=lambda text: print(f"timing {text} ...", flush=True))
    print_bench(res)
    write_json(args.json, res)
    return 0


def cmd_devices(args):
    from .backends.soundcard import list_devices
    from .report import print_devices

    devices = list_devices()
    print_devices(devices)
    write_json(args.json, {"devices": devices})
    return 0


def cmd_sim_jack(args):
    import threading

    from .backends.events import COMMANDS
    from .backends.jack_sim import JackSimulator, command
    from .backends.simulator import Simulator
    from .backends.stream import no_stalls
    from .errors import DeviceError

    r = load_rig(args.rig)
    sim = Simulator(r, noise=not args.no_noise)
    with no_stalls(), JackSimulator(sim, name=args.name) as js:
        print(f"JACK client {js.name!r} ready: {sim.inputs} capture ports (mics), {sim.outputs} playback ports "
              f"(loudspeakers), {sim.rate_hz} Hz, rig {r.name}", flush=True)
        print(f"use it as the sound card: --backend soundcard --device {js.name} (or device.name: {js.name}); "
              f"commands on stdin: {COMMANDS}; Ctrl+C to stop", flush=True)
        stop = threading.Event()
        if args.duration:
            threading.Timer(args.duration, stop.set).start()

        def commands():
            for line in sys.stdin:
                if line.strip() == "quit":
                    break
                reply = command(sim, line)
                if reply:
                    print(reply, flush=True)
            else:
                return  # end of input: keep running until the duration or Ctrl+C
            stop.set()

        threading.Thread(target=commands, daemon=True).start()
        try:
            while not stop.wait(0.2) and js.lost is None and js.error is None:
                pass
        except KeyboardInterrupt:
            pass
        if js.lost is not None:
            raise DeviceError(f"the JACK server let {js.name!r} go after {js.periods} periods: {js.lost}")
        if js.error is not None:
            raise js.error
        print(f"{js.periods} periods simulated, {js.xruns} JACK xruns, {js.late} periods late (recorded as NaN)",
              flush=True)
    return 0


def _celsius(text):
    """An air temperature in degC, for --temperature."""
    try:
        t = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of degC") from None
    if not -50.0 <= t <= 60.0:
        raise argparse.ArgumentTypeError(f"{t:g} degC is not an air temperature (-50 to 60)")
    return t


def _run_args(p):
    p.add_argument("--duration", type=float, default=40.0, metavar="S", help="seconds in all (default 40)")
    p.add_argument("--before", type=float, default=5.0, metavar="S",
                   help="seconds without control first, the reference (default 5)")
    p.add_argument("--after", type=float, default=5.0, metavar="S",
                   help="the last seconds of the run, evaluated as converged (default 5)")
    p.add_argument("--step", type=float, default=None, help="FELMS step (default: the rig's control.step)")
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
  anc-audio check RIG                 validate a rig file (anything a later command would refuse)
  anc-audio probe RIG                 pre-flight: input levels, which inputs hear each output, wiring mismatches
  anc-audio export DIR --sofa F.sofa  a calibration's FRFs and impulse responses for other tools (SOFA, WAV)
  anc-audio calibrate RIG             sweeps with the body in place and removed -> calibrate/NAME/
  anc-audio run RIG                   the controller, live levels; Ctrl+C fades out and stops
  anc-audio study RIG                 what the arrangement can achieve, from the physics alone

RIG is a YAML file or the name of a bundled rig (paper-config1, -2, -3, soundcard-template).
Errors are one line and exit status 1 (--debug: the traceback). Every command's keys and figures are
in README.md."""


def _with_debug(add_parser):
    """Every subcommand takes --debug too, so that it works before or after the subcommand's name."""

    def add(*args, **kwargs):
        p = add_parser(*args, **kwargs)
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
        return p

    return add


def build_parser():
    parser = argparse.ArgumentParser(prog="anc-audio", description=HELP, epilog=EPILOG,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"anc-audio {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    sub.add_parser = _with_debug(sub.add_parser)

    p = sub.add_parser("check", help="validate a rig file and print a summary")
    p.add_argument("rig", help="rig file, or the name of a bundled rig")
    p.add_argument("--json", metavar="FILE", help="write a machine-readable summary")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("scene", help="compute (or reuse) a simulated rig's transfer matrices")
    p.add_argument("rig", help="rig file, or the name of a bundled rig")
    p.add_argument("--cache", metavar="DIR", help="cache folder (default: cache/ beside the rig file, or the user's "
                   "cache where that cannot be written)")
    p.add_argument("--json", metavar="FILE", help="write a machine-readable summary")
    p.add_argument("--scheduler", metavar="ADDRESS", help=SCHEDULER_HELP)
    p.set_defaults(func=cmd_scene)

    p = sub.add_parser("study", help="the paper's numerical study: estimation, optimal control, far field")
    p.add_argument("rig", nargs="+", help="rig files or names of bundled rigs (each needs a scene)")
    p.add_argument("--frequency", type=float, nargs="+", metavar="HZ", help="default: each rig's control tones")
    p.add_argument("--lambda", dest="lam", type=_lambda_arg, default="auto",
                   help="Tikhonov lambda for G: auto (default: calibrate's rule, against the noise the rig's "
                        "calibration will measure), gcv, none or a number relative to the largest singular value")
    p.add_argument("--effort", type=float, default=None,
                   help="effort weighting of the optimal control, relative to s_max(H)^2 (default 1e-6)")
    p.add_argument("--inner-subset", type=int, default=0, metavar="N",
                   help="also estimate from N inner mics spread over the set (the sensors-per-wavelength rule)")
    p.add_argument("--workers", type=int, default=0, help="parallel jobs (default: one per core)")
    p.add_argument("--scheduler", metavar="ADDRESS", help=SCHEDULER_HELP)
    p.add_argument("--out", default="runs", metavar="DIR", help="folder for the figures (default: runs)")
    p.add_argument("--json", metavar="FILE", help="write a machine-readable summary")
    p.set_defaults(func=cmd_study)

    p = sub.add_parser("calibrate", help="measure FRFs with and without the body; identify G, H_i and H_p")
    p.add_argument("rig", help="rig file, or the name of a bundled rig")
    p.add_argument("--out", metavar="DIR", help="calibration folder (default: calibrate/NAME)")
    p.add_argument("--stage", choices=("present", "removed"), help="measure one stage only (the other is kept "
                   "from the folder, or measured later)")
    p.add_argument("--yes", action="store_true", help="answer the prompts (body in place, body removed) for scripts")
    p.add_argument("--lambda", dest="lam", type=_lambda_arg, default=None,
                   help="Tikhonov lambda: auto (discrepancy principle, GCV fallback), gcv, none or a number "
                        "relative to the largest singular value (default: the rig's calibration.lambda)")
    p.add_argument("--temperature", type=_celsius, default=None, metavar="C",
                   help="the air's temperature now, kept with the calibration for run --temperature (default: "
                        "the rig's calibration.temperature_c, else the simulator's air)")
    _backend_args(p)
    p.add_argument("--json", metavar="FILE", help="write a machine-readable summary")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("probe", help="pre-flight: every input's level and state, which inputs hear each output "
                                     "(delay, polarity), mismatches with the rig's channel map")
    p.add_argument("rig", help="rig file, or the name of a bundled rig")
    p.add_argument("--yes", action="store_true", help="answer the prompts for scripts")
    p.add_argument("--calibrator", type=float, metavar="DB", help="then read a sound calibrator of DB dB SPL "
                   "(e.g. 94) held on one mic at a time: each mic's sensitivity, for device.mic_sensitivity")
    p.add_argument("--calibrator-hz", type=float, default=None, metavar="HZ",
                   help="the calibrator's frequency (default 1000)")
    p.add_argument("--calibration", metavar="DIR", help="compare the wiring with what this calibration of the rig "
                   "measured (default: calibrate/NAME where it holds one that matches the rig; else the rig's "
                   "positions)")
    _backend_args(p)
    p.add_argument("--json", metavar="FILE", help="write a machine-readable summary")
    p.set_defaults(func=cmd_probe)

    p = sub.add_parser("identify", help="identify again from the FRFs stored in a calibration folder, or build a "
                                        "calibration from another tool's measurements (--from)")
    p.add_argument("folder", nargs="?", help="calibration folder (e.g. calibrate/paper-config3)")
    p.add_argument("--from", dest="source", metavar="FILE", help="measurements made elsewhere: a SOFA file "
                   "(GeneralTF-E or GeneralFIR-E) or a folder of WAV impulse responses with its map.yaml")
    p.add_argument("--rig", help="with --from: the rig the measurements are of")
    p.add_argument("--out", metavar="DIR", help="with --from: the calibration folder (default: calibrate/NAME)")
    p.add_argument("--lambda", dest="lam", type=_lambda_arg, default=None,
                   help="as for calibrate (default: the stored rig's calibration.lambda)")
    p.add_argument("--json", metavar="FILE", help="write a machine-readable summary")
    p.set_defaults(func=cmd_identify)

    p = sub.add_parser("export", help="write a calibration's measurements for other tools: SOFA (AES69), WAV "
                                      "impulse responses")
    p.add_argument("folder", help="calibration folder (e.g. calibrate/paper-config3)")
    p.add_argument("--sofa", metavar="FILE", help="FILE (GeneralTF-E: the FRFs) and FILE-ir.sofa (GeneralFIR-E)")
    p.add_argument("--wav", metavar="DIR", help="one multichannel WAV impulse response per stage and source, and "
                   "map.yaml")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("run", help="run the controller: FELMS on the scattered-error estimate, live levels")
    p.add_argument("rig", help="rig file, or the name of a bundled rig")
    p.add_argument("--calibration", metavar="DIR", help="calibration folder (default: calibrate/NAME)")
    _run_args(p)
    _backend_args(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("demo", help="calibrate a rig (paper-config3) on the simulator if needed, run it, show the "
                                    "result")
    p.add_argument("rig", nargs="?", default="paper-config3",
                   help="rig file or bundled rig with a scene (default: paper-config3; also paper-config3-broadband)")
    _run_args(p)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("bench", help="how much of one core the controller needs, rig by rig, and the simulator")
    p.add_argument("rig", nargs="*", default=[],
                   help="rigs to time besides the paper's three configurations (their channel counts, rates, "
                        "block size, update block and precision)")
    p.add_argument("--taps", default="32", metavar="N",
                   help="taps of the paths and the control filters (default 32; 'rig': each rig's own)")
    p.add_argument("--update", type=int, metavar="N", help="override control.update (samples per W update)")
    p.add_argument("--precision", choices=("float64", "float32"), help="override control.precision")
    p.add_argument("--block", type=int, metavar="FRAMES", help="override device.blocksize")
    p.add_argument("--repeats", type=int, default=7, help="timed repeats per case (medians; default 7)")
    p.add_argument("--simulator", default="paper-config3", metavar="RIG",
                   help="rig whose loopback simulator is timed (default paper-config3)")
    p.add_argument("--no-simulator", action="store_true", help="skip the simulator")
    p.add_argument("--json", metavar="FILE", help="write a machine-readable summary")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("devices", help="list the audio devices PortAudio sees, with channels and rates")
    p.add_argument("--json", metavar="FILE", help="write a machine-readable summary")
    p.set_defaults(func=cmd_devices)

    p = sub.add_parser("sim-jack", help="run a rig's simulator as a JACK client: a virtual sound card")
    p.add_argument("rig", help="rig file, or the name of a bundled rig (needs a scene)")
    p.add_argument("--name", default="anc-sim", help="JACK client and device name (default: anc-sim)")
    p.add_argument("--no-noise", action="store_true", help="no background or microphone noise")
    p.add_argument("--duration", type=float, default=0.0, metavar="S", help="stop after S seconds (default: "
                   "run until Ctrl+C)")
    p.set_defaults(func=cmd_sim_jack)
    return parser


def _check_outputs(args):
    """Refuse, before any work, a --json file that could not be written at the end."""
    from .files import check_destination

    if getattr(args, "json", None):
        check_destination(args.json, what="--json file", file=True)


def main(argv=None):
    """The command line; `argv` defaults to the process's (then a hung audio device cannot hang the exit)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    code, message = 0, None
    try:
        _check_outputs(args)
        code = args.func(args)
    except AncError as exc:
        if args.debug:
            raise
        code, message = 1, f"anc-audio: error: {exc}\n"
    except KeyboardInterrupt as exc:  # a take's Interrupted says which signal, after its fade-out
        code, message = 128 + getattr(exc, "signum", 2), "Interrupted by user\n"
    if message:
        sys.stderr.write(message)
    if argv is None:
        _exit_past_portaudio(code)
    if message:
        sys.exit(code)
    return code


def _exit_past_portaudio(code):
    """Exit at once, without PortAudio's clean-up at exit, when a sound-card command failed or PortAudio was
    left hanging: on a dead JACK server that clean-up hangs, or aborts the process on an assertion."""
    sd_backend = sys.modules.get("anc_audio.backends.soundcard")
    if sd_backend is not None and "sounddevice" in sys.modules and (code != 0 or sd_backend.stuck()):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
