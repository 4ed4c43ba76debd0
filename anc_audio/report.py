"""What the commands print: summaries, tables and progress bars (rich)."""

import contextlib
import dataclasses

import numpy as np

from . import mesh_files
from ._schema import ranges
from .acoustics import cabinets
from .acoustics.scene import spec_from_rig


def check_summary(rig):
    """The JSON summary of ``anc-audio check``: see docs/commands/check.md for its keys."""
    out = {
        "name": rig.name,
        "backend": rig.backend,
        "frequency_hz": rig.control.frequency_hz,
        "tones": list(rig.control.frequencies),
        "control_rate_hz": rig.control.rate_hz,
        "samplerate_hz": rig.device.samplerate_hz,
        "channels": {"inner": list(rig.channels.inner), "outer": list(rig.channels.outer),
                     "actuators": list(rig.channels.actuators), "primary": rig.channels.primary,
                     "reference": rig.channels.reference},
        "reference_source": rig.control.source, "track_hz": rig.control.track_hz,
        "hash": rig.hash(),
        "to_decide": _to_decide(rig),
        "cautions": cautions(rig),
    }
    sc = rig.scene
    if sc is None:
        out.update(speed_of_sound=None, body=None, positions=None, floor=None, between_stages=None, cabinets=[])
        return out
    out["floor"] = None if sc.floor is None else {"z": sc.floor.z}
    out["cabinets"] = [{"holds": name, "size": list(box.size), "center": list(box.center),
                        "rotation_deg": list(box.rotation_deg)} for name, box in cabinets.of_scene(sc)]
    out["between_stages"] = None if sc.between_stages is None else dataclasses.asdict(sc.between_stages)
    b = sc.body
    pr = sc.primary
    out["speed_of_sound"] = sc.speed_of_sound
    out["body"] = {"shape": b.shape, "size": list(b.size), "center": list(b.center),
                   "rotation_deg": list(b.rotation_deg)}
    if b.shape == "wall":
        out["body"]["wall"] = {"point": list(b.wall.point), "normal": list(b.wall.normal),
                               "absorber": None if b.wall.absorber is None else dataclasses.asdict(b.wall.absorber)}
    if b.shape == "mesh":
        out["body"]["mesh"] = {"file": b.mesh.name, "elements": len(b.mesh.faces), "digest": b.mesh.digest,
                               "notes": mesh_notes(sc)}
    out["positions"] = {
        "inner": sc.inner.tolist(), "outer": sc.outer.tolist(), "actuators": sc.actuators.tolist(),
        "primary": {"point": list(pr.position)} if pr.kind == "point" else {"plane_wave_from": list(pr.direction)},
        "reference_mic": None if sc.reference_mic is None else list(sc.reference_mic),
    }
    out["solver"] = spec_from_rig(rig).solver
    out["min_distance_to_body_m"] = {g: float(np.min(b.distance(getattr(sc, g)))) if b.shape != "none" else None
                                     for g in ("inner", "outer", "actuators")}
    return out


def mesh_notes(scene):
    """What reading a mesh body's file did, and what the scene's band does to its elements: lines naming the
    file ([] for another body)."""
    body = scene.body
    if body.shape != "mesh":
        return []
    cut = mesh_files.refinement(body.mesh, scene.band_hz[1], scene.speed_of_sound, scene.elements_per_wavelength)
    return list(body.mesh.notes) + ([cut] if cut else [])


def cautions(rig):
    """What in the rig is allowed but likely to hurt a run, a line each (``check`` prints them, ``run`` too)."""
    c = rig.control
    out = []
    beat = c.beat if c.reference != "broadband" and c.algorithm != "felms" else None  # the tone-wise preconditioner
    if beat and c.update < beat[2]:
        a, b, n = beat
        out.append(f"{rig.path}: control.update {c.update} is shorter than the tones' beat period ({a:g} and {b:g} "
                   f"Hz, {b - a:g} Hz apart: {n} control samples at {c.rate_hz:g} Hz): an update block then holds "
                   f"part of a beat, the tones' cross terms do not cancel in its gradient, the preconditioner "
                   f"scales them up on weak modes, and one may drift; an update of {n} or more holds a whole beat")
    return out


def _to_decide(rig):
    """The keys its file still marks DECIDE (a file of `rig new`'s), or [] (a file that cannot be read again)."""
    from .rig_new import undecided

    try:
        return undecided(open(rig.path, encoding="utf-8").read())
    except (OSError, UnicodeDecodeError, TypeError):
        return []


def print_check(rig, summary):
    from rich.console import Console
    from rich.table import Table

    console = Console()
    console.print(f"[bold]{rig.name}[/bold] ({rig.backend}): {rig.description.strip()}")
    t = Table(show_header=True, header_style="bold")
    for col in ("group", "channels", "count", "nearest to body (m)"):
        t.add_column(col)
    near = summary.get("min_distance_to_body_m") or {}
    for g in ("inner", "outer", "actuators"):
        ch = getattr(rig.channels, g)
        d = near.get(g)
        t.add_row(g, ranges(ch), str(len(ch)), "-" if d is None else f"{d:.3f}")
    console.print(t)
    c = rig.control
    what = (f"broadband {c.band_hz[0]:g}-{c.band_hz[1]:g} Hz" if c.reference == "broadband"
            else ", ".join(f"{f:g}" for f in c.frequencies) + " Hz")
    console.print(f"device {rig.device.samplerate_hz} Hz, block {rig.device.blocksize}; control {what} at "
                  f"{c.rate_hz:g} Hz, {c.taps} taps (paths {c.path_taps}), W updated every {c.update} sample(s), "
                  f"{c.precision}, step {c.step}")
    ch = rig.channels
    source = {"acoustic": f"acoustic: the mic on input {ch.reference}, the loudspeakers' feedback into it removed",
              "internal": "internal: the tone tracked from the inner mics"
                          + (f" within {c.track_hz:g} Hz of {c.frequency_hz:g} Hz" if c.track_hz else "")}.get(
        c.source, f"the primary's electric drive on input {ch.reference}" if ch.primary is None else
        "the primary's drive, generated on output " + str(ch.primary))
    console.print(f"reference: {source}")
    if rig.scene is not None:
        sc = rig.scene
        size = " x ".join(f"{v:.4g}" for v in sc.body.size) + " m"
        if sc.body.shape == "wall":
            w = sc.body.wall
            point, normal = (", ".join(f"{v:.4g}" for v in vec) for vec in (w.point, w.normal))
            size = (f"through ({point}) m facing ({normal}), "
                    + ("rigid" if w.absorber is None else f"lined: {w.absorber.thickness_m:g} m of "
                       f"{w.absorber.flow_resistivity_pa_s_m2:g} Pa s/m^2"))
        console.print(f"body {sc.body.shape} {size}, c = {sc.speed_of_sound:.1f} m/s, "
                      f"primary {sc.primary.kind}, solver {summary['solver']}")
        for line in mesh_notes(sc):
            console.print(line, markup=False, highlight=False)
        held = [(name, tuple(float(v) for v in c.size)) for name, c in (("loudspeakers", sc.cabinets),
                                                                         ("the primary", sc.primary_cabinet)) if c]
        if held:
            console.print("cabinets (width x height x depth): " + "; ".join(
                f"{name} {' x '.join(f'{v:g}' for v in size)} m" for name, size in held))
    for line in summary.get("cautions", []):
        console.print("[yellow]caution[/yellow]: " + line.replace("[", r"\["), highlight=False)
    if summary.get("to_decide"):
        console.print(f"[yellow]still to decide[/yellow] (marked DECIDE in {rig.path}; until then the values "
                      f"written there are used): {', '.join(summary['to_decide'])}")
    console.print("[green]rig OK[/green]")


@contextlib.contextmanager
def progress_bar(label, total):
    """A rich progress bar; yields ``advance(done, total)``."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  transient=False) as prog:
        task = prog.add_task(label, total=total)

        def advance(done, total):
            prog.update(task, completed=done, total=total)

        yield advance


STUDY_KEYS = ("name", "frequency_hz", "counts", "elements", "lambda", "lambda_relative", "lambda_rule", "noise_norm",
              "condition_T_in",
              "estimation_error", "estimation_error_unregularized", "control_error", "reduction_db", "per_mic",
              "subset", "warnings", "figure")


def study_json(results):
    """JSON summary of a study: the case itself for one case, else ``{"cases": [...]}``."""
    cases = [{k: r[k] for k in STUDY_KEYS if k in r} for r in results]
    return cases[0] if len(cases) == 1 else {"cases": cases}


def print_study(results):
    from rich.console import Console
    from rich.table import Table

    import sys

    t = Table(title="study: scattered noise, optimal control of the estimate (reductions in dB)")
    for col in ("rig", "f Hz", "inner/outer/act", "est. error", "control error", "error mics mean/min",
                "far field mean/min", "z=0 mean/min", "y=0 mean/min", "R=3 m z=0 mean"):
        t.add_column(col, justify="right")
    for r in results:
        d, c = r["reduction_db"], r["counts"]
        est = f"{100 * r['estimation_error']:.1f}%"
        if "subset" in r:
            est += f" ({r['subset']['inner']} inner: {100 * r['subset']['estimation_error']:.1f}%)"
        t.add_row(r["name"], f"{r['frequency_hz']:g}", f"{c['inner']}/{c['outer']}/{c['actuators']}", est,
                  f"{100 * r['control_error']:.2g}%", f"{d['error_sensors_mean']:.1f} / {d['error_sensors_min']:.1f}",
                  f"{d['farfield_mean']:.1f} / {d['farfield_min']:.1f}",
                  f"{d['plane_z0_mean']:.1f} / {d['plane_z0_min']:.1f}",
                  f"{d['plane_y0_mean']:.1f} / {d['plane_y0_min']:.1f}", f"{d['near_z0_mean']:.1f}")
    Console(width=None if sys.stdout.isatty() else 200).print(t)
    for r in results:
        for w in r.get("warnings", []):
            print(f"warning: {r['name']} at {r['frequency_hz']:g} Hz: {w}")
        print(f"figure: {r['figure']}")


def print_devices(devices):
    """Table of the audio devices PortAudio sees."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title="audio devices (PortAudio)")
    for col in ("#", "name", "host API", "in", "out", "default rate"):
        table.add_column(col, justify="right" if col in ("#", "in", "out", "default rate") else "left")
    for d in devices:
        table.add_row(("*" if d["default"] else "") + str(d["index"]), d["name"], d["hostapi"], str(d["inputs"]),
                      str(d["outputs"]), f"{d['default_samplerate_hz']:g} Hz")
    Console().print(table)
    if not devices:
        print("no devices: is the interface connected, or a JACK server running?")


@contextlib.contextmanager
def take_progress():
    """Progress of calibration takes: one bar per stage; yields ``progress(stage, done, total, take)``."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()) as prog:
        tasks = {}

        def progress(stage, done, total, take):
            if stage not in tasks:
                tasks[stage] = prog.add_task(f"body {stage}", total=total)
            prog.update(tasks[stage], completed=done, description=f"body {stage}: {take}")

        yield progress


def print_calibration(s):
    """Summary table of a calibration."""
    from rich.console import Console
    from rich.table import Table

    lam = s["lambda"]
    t = Table(title=f"calibration of {s['name']} ({s.get('folder', '')})", show_header=False)
    t.add_column("", style="bold")
    t.add_column("")
    t.add_row("control frequency", f"{s['frequency_hz']:g} Hz")
    if s["estimation_error"] is None:
        t.add_row("estimation error", f"not measured: no primary output and no reference input (lambda "
                                      f"{lam['method']}: {lam['relative']:.2e} x s_max)")
    else:
        t.add_row("estimation error", f"{100 * s['estimation_error']:.1f} % (lambda {lam['method']}: "
                  f"{lam['relative']:.2e} x s_max), {100 * s['estimation_error_unregularized']:.1f} % without")
    t.add_row("condition of T_in", f"{lam['condition_T_in']:.3g}")
    t.add_row("worst path SNR", f"{s['snr_db_min']:.1f} dB (median over the band)")
    t.add_row("round trip", "not measured (no reference)" if not s["round_trip_s"] == s["round_trip_s"]
              else f"{1e3 * s['round_trip_s']:.2f} ms (reference input)")
    t.add_row("FIRs at f0", ", ".join(f"{k} {100 * v:.2g} %" for k, v in s["fir_error_at_f0"].items()))
    if "fir_error_band_median" in s:
        t.add_row("FIRs in the band (median)",
                  ", ".join(f"{k} {100 * v:.2g} %" for k, v in s["fir_error_band_median"].items()))
    t.add_row("audio / wall time", f"{s['measurement_seconds']:.1f} s / {s['wall_seconds']:.1f} s")
    for note in s.get("notes", []):
        t.add_row("note", note)
    Console().print(t)


def print_run(s):
    """Result table of a run."""
    from rich.console import Console
    from rich.table import Table

    red = s["reduction_db"]
    tones = s.get("tones") or []
    where = (f"{s['band_hz'][0]:g}-{s['band_hz'][1]:g} Hz (broadband)" if s.get("band_hz")
             else ", ".join(f"{x['frequency_hz']:g}" for x in tones) + " Hz" if tones else f"{s['frequency_hz']:g} Hz")
    t = Table(title=f"run of {s['name']} at {where} ({s['backend']}): scattered noise at the outer mics, "
                    "dB quieter")
    keys = ("measured_mean", "measured_min", "estimated_mean", "truth_mean", "optimum_mean")
    if tones:
        t.add_column("tone", justify="right")
    for col in keys:
        t.add_column(col.replace("_", " "), justify="right")
    for x in tones:  # a row per tone, then all of them together
        t.add_row(f"{x['frequency_hz']:g} Hz", *(f"{x[k]:.1f}" if x.get(k) is not None else "-" for k in keys))
    t.add_row(*(["all"] if tones else []), *(f"{red[k]:.1f}" if red.get(k) is not None else "-" for k in keys))
    Console().print(t)
    margin = red.get("causality_margin_ms")
    if margin is not None and margin < 0:
        print(f"warning: the reference knows the primary's noise {-margin:.1f} ms later than the loudspeakers "
              "can act on it (broadband control needs it earlier): drive the primary from anc-audio "
              "(channels.primary), take the reference closer to the source, or shorten the block")
    for what in ("measured", "estimated"):
        if red and not red.get(f"{what}_reliable", True):
            print(f"the {what} reduction is unreliable: {red[f'{what}_unreliable_because']}")
    from .control.inputs import fault_lines  # (it loads the compiled kernels: not for `check`)

    for line in fault_lines(s.get("faults", [])):
        print("fault: " + line)
    for hold in s.get("holds") or []:
        end = "the end" if hold["until_s"] is None else f"{hold['until_s']:.1f} s"
        print(f"control held, the loudspeakers faded, from {hold['time_s']:.1f} s to {end}: {hold['why']}")
    if red.get("truth_null_because"):
        print(f"no truth: {red['truth_null_because']}")
    h = s.get("health")
    if h and h["inner_mismatch_db"] is not None:
        print(f"calibration's health: mismatch inner {h['inner_mismatch_db']:.1f} dB, outer "
              f"{h['outer_mismatch_db']:.1f} dB at the end (worst {h['inner_mismatch_max_db']:.1f}, "
              f"{h['outer_mismatch_max_db']:.1f} dB); " + (f"{len(h['warnings'])} warning(s), the first at "
                                                          f"{h['warnings'][0]['time_s']:.1f} s: "
                                                          f"{h['warnings'][0]['cause']}" if h["warnings"] else
                                                          "it matches the rig"))
    cb = s["callback"]
    state = "DIVERGED: " + s["reason"] if s["diverged"] else s["state"]
    if s.get("reason") and not s["diverged"]:
        state += f" ({s['reason']})"
    conv = s["converged_after_s"]
    conv = f"converged after {conv:.1f} s of control" if conv is not None else "not converged"
    print(f"state {state}; {conv}; xruns {s['xruns']}; "
          f"callback mean {cb['mean_ms']:.2f} ms, p99 {cb['p99_ms']:.2f} ms, max {cb['max_ms']:.2f} ms of "
          f"{cb['block_ms']:.2f} ms; {s['audio_seconds']:.0f} s of audio in {s['wall_seconds']:.1f} s")
    if s.get("tracked_hz") is not None:
        print(f"reference: internal, the tone tracked from the inner mics at {s['tracked_hz']:.2f} Hz at the end "
              "(nothing measured reads the scattered field without a reference: the estimate and, on the "
              "simulator, the truth)")
    if "figure" in s:
        print(f"log {s['log']}, figure {s['figure']}")


def print_bench(res):
    """Table of `anc-audio bench`."""
    from rich.console import Console
    from rich.table import Table

    t = Table(title="controller per-block work on one core (front-end + FELMS, synthetic data, medians)")
    cols = ("case", "in/out/act", "taps", "rate Hz", "block", "update", "prec.", "us/sample", "core", "GFLOP/s",
            "of peak", "FELMS us/s.", "NumPy us/s.", "ratio")
    for c in cols:
        t.add_column(c, justify="right", no_wrap=True)
    for c in res["cases"]:
        t.add_row(c["name"], f"{c['inner']}/{c['outer']}/{c['actuators']}", str(c["taps"]),
                  f"{c['control_rate_hz']:g}", str(c["blocksize"]), str(c["update"]), "f" + c["precision"][-2:],
                  f"{c['us_per_sample']:.1f}", f"{c['core_fraction']:.3f}", f"{c['gflops']:.1f}",
                  f"{100 * c['gemm_fraction']:.0f} %", f"{c['felms_us_per_sample']:.2f}",
                  f"{c['numpy_us_per_sample']:.0f}", f"{c['numpy_ratio']:.1f}")
    console = Console()
    Console(width=max(console.width, 160)).print(t)  # a narrow terminal or a pipe would cut the figures
    peaks = ", ".join(f"{k} {v:.1f}" for k, v in res["gemm_peak_gflops_by_precision"].items())
    print(f"one-thread GEMM peak (numpy matmul 1024^3): {peaks} GFLOP/s")
    products = {c["name"]: "packed path matrices" if c["products"] == "packed" else "OpenBLAS" for c in res["cases"]}
    print("the FELMS's large products: " + ", ".join(f"{name} {how}" for name, how in products.items()))
    if res.get("by_block"):
        t = Table(title="core fraction against the block (frames per callback; medians, one thread)")
        t.add_column("case", justify="right", no_wrap=True)
        for b in res["blocks"]:
            t.add_column(f"{b}", justify="right", no_wrap=True)
        for name, fractions in res["by_block"].items():
            t.add_row(name, *(f"{v:.3f}" for v in fractions))
        Console(width=max(console.width, 100)).print(t)
    if res.get("simulator_realtime_factor") is not None:
        s = res["simulator"]
        print(f"loopback simulator ({s['rig']}, block {s['blocksize']}): real-time factor {s['median']:.1f} "
              f"(median of {len(s['runs'])}), {s['us_per_block']:.0f} us per block")


def print_probe(s):
    """The probe's tables: every input's level and state, then each output's first inputs, then what is wrong."""
    from rich.console import Console
    from rich.table import Table

    def db(v):
        return "silent" if v is None else f"{v:.1f}"

    spl = any(e["rms_db_spl"] is not None for e in s["inputs"])
    t = Table(title=f"probe of {s['rig']}: inputs, {s['samplerate_hz']} Hz (dBFS: RMS re full scale)")
    cols = ("input", "role", "RMS dBFS", "peak dBFS", "band floor dBFS") + (("dB SPL",) if spl else ()) + ("state",)
    for col in cols:
        t.add_column(col, justify="right")
    for e in s["inputs"]:
        row = [str(e["input"]), e["role"], db(e["rms_dbfs"]), db(e["peak_dbfs"]), db(e["floor_dbfs"])]
        if spl:
            row.append("" if e["rms_db_spl"] is None else f"{e['rms_db_spl']:.1f}")
        t.add_row(*row, e["state"] if e["state"] == "ok" else f"[bold red]{e['state']}[/]")
    w = Table(title="wiring: the input that hears each output first (delay, polarity), the next ones (ms)")
    for col in ("output", "role", "heard first at", "as early", "next"):
        w.add_column(col, justify="left")
    for o in s["wiring"]:
        h = o["heard"]
        n = len(o["first"])
        first = (f"input {h[0]['input']} ({h[0]['role']}) {1e3 * h[0]['delay_s']:.2f} ms "
                 f"{'+' if h[0]['polarity'] > 0 else '-'}") if h else "[bold red]no input[/]"
        w.add_row(str(o["output"]), o["role"], first, ", ".join(str(x["input"]) for x in h[1:n]),
                  ", ".join(f"{x['input']} ({1e3 * x['delay_s']:.2f})" for x in h[n:n + 2]))
    console = Console()
    console.print(t)
    console.print(w)
    trip = s["round_trip_s"]
    console.print("round trip: " + ("unknown" if trip is None else f"{1e3 * trip:.2f} ms")
                  + f" ({s['round_trip_from']})")
    for line in s["mismatches"]:
        console.print(f"[bold red]mismatch:[/] {line}")
    for f in s["faults"]:
        console.print(f"[bold red]fault:[/] input {f['channel']} ({f['role']}) {f['kind']}")
    if not s["mismatches"] and not s["faults"]:
        console.print("wiring and inputs as the rig says")
    sens = s.get("sensitivity")
    if sens:
        for line in sens["notes"]:
            console.print(f"calibrator: {line}")
        if sens["mic_sensitivity"]:
            console.print("for the rig file (dBFS that 94 dB SPL reads):\n  device:\n    mic_sensitivity: {"
                          + ", ".join(f"{c}: {v:g}" for c, v in sens["mic_sensitivity"].items()) + "}")
