"""The ``anc-audio`` command: one small function per subcommand.

Every :class:`~anc_audio.errors.AncError` becomes ``anc-audio: error: ...`` on
one line and exit status 1; ``--debug`` shows the traceback instead.
"""

import contextlib
import json
import os
import sys
from pathlib import Path

from .errors import AncError, RigError
from .signals import TermAsInterrupt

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
    from .files import describe, finite_or_null, plain, write_text_atomic

    try:
        write_text_atomic(path, json.dumps(finite_or_null(plain(data)), indent=2, allow_nan=False) + "\n")
    except OSError as exc:
        raise AncError(f"{path}: cannot write the --json file: {describe(exc)}") from None


def cmd_check(args):
    from .report import check_summary, print_check

    r = load_rig(args.rig)
    summary = check_summary(r)
    print_check(r, summary)
    if args.figure:
        from .figures import rig_figure

        summary["figure"] = str(rig_figure(r, args.figure))
        print(f"figure {summary['figure']}")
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
        from .backends.lab_drift import knocked_scenes

        with _scheduler(args.scheduler) as executor, progress_bar(f"scene {r.name}", len(freqs)) as advance:
            tr = scene.load_or_compute(spec, freqs, cache_dir, r.name, executor=executor, progress=advance,
                                       along=knocked_scenes(r.scene, spec))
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


CALIBRATOR_MIN_HZ = 20.0  # the probe's take holds at least 20 of its periods a second


def _check_calibrator(args, r):
    """A calibrator's level and frequency, refused before any take when no calibrator gives them."""
    import math

    if args.calibrator is None:
        if args.calibrator_hz is not None:
            raise AncError("--calibrator-hz: give --calibrator DB too (the calibrator's level)")
        return
    hz = 1000.0 if args.calibrator_hz is None else args.calibrator_hz
    nyquist = r.device.samplerate_hz / 2
    if not (math.isfinite(hz) and CALIBRATOR_MIN_HZ <= hz < 0.9 * nyquist):
        raise AncError(f"--calibrator-hz {hz:g}: a calibrator's tone is {CALIBRATOR_MIN_HZ:g} Hz to {0.9 * nyquist:g} "
                       "Hz (0.9 x the device's Nyquist frequency); 250 or 1000 Hz as a rule")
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
        cal = identify_from(args.source, r, folder, lam=args.lam, replace_measured=args.out is not None)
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
    from .report import cautions, print_run
    from .signals import Held

    from .records import CSV_ROW_BYTES

    out = _run_folder(args, r)
    blocks = args.duration * r.device.samplerate_hz / r.device.blocksize  # its log grows a row a block
    check_destination(out, (8 << 20) + int(blocks * CSV_ROW_BYTES), "run folder", ControlError)  # before, not after
    if args.temperature is not None:
        from .calibration.paths import at_temperature

        from .rig import speed_of_sound

        measured = cal.temperature_c
        cal = at_temperature(cal, args.temperature)
        print(f"calibration warped from {measured:g} to {args.temperature:g} degC (speed of sound "
              f"{speed_of_sound(measured):.1f} -> {speed_of_sound(args.temperature):.1f} m/s)")
    for line in cautions(r):
        print(f"caution: {line}")
    with Held() as held:  # from the end of the stream: the evaluation, the records, the summary and --json whole
        result = monitor.run(r, backend, cal, duration_s=args.duration, before_s=args.before, after_s=args.after,
                             step=args.step, display=not args.no_display, out_dir=out, events=_events(args, r),
                             held=held)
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

    if args.figure and not args.blocks:
        raise AncError("--figure draws the core fraction against the block: give --blocks too")
    names = list(args.rig) + [n for n in bench.PAPER_RIGS if n not in args.rig]
    rigs = [load_rig(n) for n in names]
    sim_rig = None if args.no_simulator else load_rig(args.simulator)
    kw = dict(taps=None if args.taps == "rig" else int(args.taps), update=args.update, precision=args.precision,
              repeats=args.repeats, simulator_rig=sim_rig, progress=lambda text: print(f"timing {text} ...",
                                                                                       flush=True))
    res = bench.sweep(rigs, args.blocks, **kw) if args.blocks else bench.run(rigs, blocksize=args.block, **kw)
    print_bench(res)
    if args.figure:
        from .figures import bench_figure

        res["figure"] = str(bench_figure(res, args.figure))
        print(f"figure {res['figure']}")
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
    from .backends.jack_sim import serve
    from .backends.simulator import Simulator

    serve(Simulator(load_rig(args.rig), noise=not args.no_noise), name=args.name, duration_s=args.duration)
    return 0


def cmd_rig(args):
    """``rig new FILE``: a commented rig file for a sound card, from what PortAudio reports of it."""
    from . import rig_new

    name = rig_new.check_file(args.file)  # before PortAudio: a file that exists is refused at once
    device = rig_new.query_device(args.device)
    text = rig_new.rig_text(device, name, inner=args.inner, outer=args.outer, actuators=args.actuators,
                            primary=args.primary, reference=args.reference, frequency_hz=args.frequency,
                            device_arg=args.device)
    rig = rig_new.write(args.file, text)
    print(f"wrote {args.file}: rig {rig.name!r} for {device['name']!r} ({rig.device.inputs} inputs, "
          f"{rig.device.outputs} outputs, {rig.device.samplerate_hz} Hz; control {rig.control.frequency_hz:g} Hz at "
          f"{rig.control.rate_hz:g} Hz); set the lines marked DECIDE, then: anc-audio check {args.file}")
    return 0


COMMANDS = {
    "check": cmd_check,
    "scene": cmd_scene,
    "study": cmd_study,
    "calibrate": cmd_calibrate,
    "probe": cmd_probe,
    "identify": cmd_identify,
    "export": cmd_export,
    "run": cmd_run,
    "demo": cmd_demo,
    "bench": cmd_bench,
    "devices": cmd_devices,
    "sim-jack": cmd_sim_jack,
    "rig": cmd_rig,
}


def build_parser():
    """The parser, its commands those of this module."""
    from .cli_args import build_parser as parser

    return parser(COMMANDS)


def _check_outputs(args):
    """Refuse, before any work, a --json file that could not be written at the end, and an output that would
    land on an input, on another output, or inside a calibration folder the command does not write."""
    from .destinations import check_command
    from .files import check_destination

    if getattr(args, "json", None):
        check_destination(args.json, what="--json file", file=True)
    if getattr(args, "figure", None):
        check_destination(args.figure, what="--figure file", file=True)
    check_command(args, resolve_rig)


def main(argv=None):
    """The command line; `argv` defaults to the process's (then a hung audio device cannot hang the exit)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:  # `anc-audio` alone: the commands, one line each
        parser.print_help()
        return 0
    code, message = 0, None
    try:
        with TermAsInterrupt():
            _check_outputs(args)
            code = args.func(args)
    except AncError as exc:
        if args.debug:
            raise
        code, message = 1, "anc-audio: error: " + " ".join(str(exc).splitlines()) + "\n"  # one line, whatever it quotes
    except KeyboardInterrupt as exc:  # a take's Interrupted says which signal, after its fade-out
        note = getattr(exc, "note", None)
        code, message = 128 + getattr(exc, "signum", 2), f"Interrupted by user{f' ({note})' if note else ''}\n"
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
