"""An active wall's figures (issue 31, part 3): what study predicts over frequency, what calibrate in place and a run
of 40 s on the simulator give at each tone and over the broadband band.

For the tonal rig (default active-wall) and its broadband twin (active-wall-broadband):
- `study` over --frequencies (the wall's reflection at the outer mics before and after the optimal control of the
  in-situ estimate, and the in-situ and removal estimation errors against the truth);
- `calibrate` (in situ, with the removal's truth beside) and `run` (40 s, its truth at every tone, or over the band).
--markdown FILE writes the table, --figure FILE the reflection at the outer mics over frequency, before and after
control (the study's curves, the runs' truths on them). Fails loudly when a run diverged or did not adapt.
--limits FILE writes what limits it: the study at the tones on variants of the tonal rig (the array sparser or
smaller than the bundled one, the source model's errors and its stated tolerance larger), --limits-only skips
the runs.

    python benchmarks/active_wall.py --markdown /tmp/active-wall.md --figure docs/_static/active-wall.png
"""

import argparse
import copy
import json
import tempfile
from pathlib import Path

import numpy as np

import yaml

from anc_audio import monitor, rig, study
from anc_audio.cli import load_rig, resolve_rig
from anc_audio.backends import open_backend
from anc_audio.calibration import calibrate


def study_curve(r, frequencies):
    """Per frequency: the mean level of the primary's reflection at the outer mics (Pa RMS over mics), before and
    after the optimal control of the in-situ estimate, and the two estimation errors."""
    out = []
    for f in frequencies:
        res = study.run_case(study.Case(r, float(f)))
        pm, sep = res["per_mic"], res["separation"]
        out.append({"frequency_hz": float(f), "before_pa": float(np.sqrt(np.mean(pm["scattered_pa"] ** 2))),
                    "after_pa": float(np.sqrt(np.mean(pm["controlled_pa"] ** 2))),
                    "reduction_db": res["reduction_db"]["error_sensors_mean"],
                    "estimation_error_in_situ": sep.get("estimation_error_in_situ", res["estimation_error"]),
                    "estimation_error_removal": sep.get("estimation_error_removal", res["estimation_error"])})
    return out


def variant(path, counts=None, size_m=None, model_scale=None):
    """The tonal rig with its inner mics' and loudspeakers' grids of `counts` x `counts` over `size_m`, or with
    its source model's errors and its stated tolerance `model_scale` times the defaults."""
    d = copy.deepcopy(yaml.safe_load(Path(path).read_text()))
    sc = d["scene"]
    if counts is not None:
        n = counts * counts
        for key in ("inner", "actuators"):
            sc[key]["lattice"].update(counts=[1, counts, counts], size=[0, size_m, size_m])
        n_out = int(np.prod(sc["outer"]["lattice"]["counts"]))
        d["channels"].update(inner=[f"1-{n}"], actuators=[f"1-{n}"], outer=[f"{n + 1}-{n + n_out}"],
                             reference=n + n_out + 1, primary=n + 1)
    if model_scale is not None:
        errors, tol = rig.ModelError(), rig.ModelTolerance()
        sc["source_model_error"] = {k: model_scale * v for k, v in vars(errors).items()}
        sc["position_error_m"] = model_scale * rig.Scene.position_error_m
        d["calibration"]["source_model"] = {k: model_scale * v for k, v in vars(tol).items()}
    return rig.from_dict(d, str(path))


VARIANTS = (("as bundled (7 x 7 over 3 x 3 m, 0.5 m apart)", {}),
            ("4 x 4 over 3 x 3 m (1 m apart)", {"counts": 4, "size_m": 3.0}),
            ("4 x 4 over 1.5 x 1.5 m (0.5 m apart)", {"counts": 4, "size_m": 1.5}),
            ("the source model's errors and tolerance x 3", {"model_scale": 3.0}),
            ("the source model's errors and tolerance x 10", {"model_scale": 10.0}))


def limits(name):
    """The study at each tone of the tonal rig and its variants: a markdown table."""
    path = resolve_rig(name)
    base = load_rig(name)
    lines = ["| arrangement | tone | in-situ estimation error | removal's | study, dB | model uncertainty / field |",
             "|---|---|---|---|---|---|"]
    for label, change in VARIANTS:
        r = variant(path, **change)
        for f in base.control.frequencies:
            res = study.run_case(study.Case(r, float(f)))
            sep = res["separation"]
            lines.append(f"| {label} | {f:g} Hz | {100 * sep['estimation_error_in_situ']:.1f} % | "
                         f"{100 * sep['estimation_error_removal']:.1f} % | "
                         f"{res['reduction_db']['error_sensors_mean']:.1f} | {sep['uncertainty_ratio']:.2f} |")
    return "\n".join(lines) + "\n"


def calibrated_run(r, folder, seconds):
    """Calibrate in place and run: (calibration summary, run summary); refuses a run that did not adapt."""
    cal = calibrate(r, open_backend(r), folder, figures=False, say=lambda line: None)
    res = monitor.run(r, open_backend(r), cal, duration_s=seconds, display=False)
    s = res.summary
    if s["state"] != "adapting" or s["diverged"]:
        raise SystemExit(f"{r.name}: the run ended {s['state']} ({s['reason']}): the figures would not be a run's")
    return cal.summary(), s


def markdown(tonal, broadband, curve):
    """The table: a row per tone and one for the band."""
    by_f = {round(c["frequency_hz"]): c for c in curve}
    lines = ["| | in-situ estimation error | removal's | study, dB | run, truth dB | run, measured dB |",
             "|---|---|---|---|---|---|"]
    cal, run = tonal
    for t in run["tones"]:
        f = t["frequency_hz"]
        c = by_f.get(round(f))
        lines.append(f"| {f:g} Hz | {100 * c['estimation_error_in_situ']:.1f} % | "
                     f"{100 * c['estimation_error_removal']:.1f} % | {c['reduction_db']:.1f} | "
                     f"{t['truth_mean']:.1f} | {t['measured_mean']:.1f} |")
    lines.append(f"| calibrate at {cal['frequency_hz']:g} Hz (in situ, its band {cal['separation']['band_hz'][0]:g}-"
                 f"{cal['separation']['band_hz'][1]:g} Hz) | {100 * cal['estimation_error_in_situ']:.1f} % | "
                 f"{100 * cal['estimation_error_removal']:.1f} % | | | |")
    cal, run = broadband
    lo, hi = run["band_hz"]
    red = run["reduction_db"]
    lines.append(f"| broadband {lo:g}-{hi:g} Hz | {100 * cal['estimation_error_in_situ']:.1f} % (at "
                 f"{cal['frequency_hz']:g} Hz) | {100 * cal['estimation_error_removal']:.1f} % | | "
                 f"{red['truth_mean']:.1f} | {red['measured_mean']:.1f} |")
    return "\n".join(lines) + "\n"


def figure(curve, tonal, broadband, path):
    from matplotlib.figure import Figure

    f = np.array([c["frequency_hz"] for c in curve])
    db = lambda pa: 20 * np.log10(np.maximum(np.asarray(pa), 1e-12) / 20e-6)  # noqa: E731
    before, after = db([c["before_pa"] for c in curve]), db([c["after_pa"] for c in curve])
    fig = Figure(figsize=(7.5, 4.2))
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(f, before, "-", color="C0", label="reflection, no control (study)")
    ax.plot(f, after, "-", color="C1", label="with control of the in-situ estimate (study)")
    for t in tonal[1]["tones"]:
        i = int(np.argmin(np.abs(f - t["frequency_hz"])))
        ax.plot([f[i]], [before[i] - t["truth_mean"]], "s", color="C3")
    ax.plot([], [], "s", color="C3", label="runs of 40 s, truth (three tones at once)")
    lo, hi = broadband[1]["band_hz"]
    band = (f >= lo) & (f <= hi)
    level = 10 * np.log10(np.mean(10 ** (before[band] / 10)))
    ax.plot([lo, hi], [level - broadband[1]["reduction_db"]["truth_mean"]] * 2, "-", color="C2", lw=3,
            label=f"broadband run {lo:g}-{hi:g} Hz, truth (its mean)")
    lo, hi = tonal[0]["separation"]["band_hz"]
    ax.axvspan(lo, hi, color="0.92", zorder=0, label="where the in-situ separation holds")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("reflection at the outer mics (dB SPL)")
    ax.set_title("the wall's reflection at the outer mics, mean over them", fontsize=9)
    ax.legend(fontsize=7, loc="center right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig", default="active-wall")
    ap.add_argument("--broadband", default="active-wall-broadband")
    ap.add_argument("--frequencies", default="40:200:5", help="start:stop:step, Hz (the tones added)")
    ap.add_argument("--seconds", type=float, default=40.0)
    ap.add_argument("--markdown")
    ap.add_argument("--figure")
    ap.add_argument("--json")
    ap.add_argument("--limits")
    ap.add_argument("--limits-only", action="store_true")
    args = ap.parse_args()
    if args.limits:
        table = limits(args.rig)
        print(table)
        Path(args.limits).write_text(table)
        if args.limits_only:
            return
    tonal_rig, band_rig = (load_rig(name) for name in (args.rig, args.broadband))
    a, b, step = map(float, args.frequencies.split(":"))
    freqs = np.unique(np.r_[np.arange(a, b + step / 2, step), list(tonal_rig.control.frequencies)])
    curve = study_curve(tonal_rig, freqs)
    with tempfile.TemporaryDirectory() as tmp:
        tonal = calibrated_run(tonal_rig, Path(tmp) / "tonal", args.seconds)
        broadband = calibrated_run(band_rig, Path(tmp) / "broadband", args.seconds)
    table = markdown(tonal, broadband, curve)
    print(table)
    if args.markdown:
        Path(args.markdown).write_text(table)
    if args.figure:
        figure(curve, tonal, broadband, args.figure)
    if args.json:
        Path(args.json).write_text(json.dumps({"curve": curve, "tonal": tonal, "broadband": broadband}, indent=1,
                                              default=float))


if __name__ == "__main__":
    main()
