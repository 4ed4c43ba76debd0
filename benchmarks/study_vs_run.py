"""Does the study predict what calibrate and run deliver? Random arrangements (anc_audio.arrangements), each
studied, then calibrated and run 30 s on the loopback simulator (--fast); one JSON line per case.

    .venv/bin/python benchmarks/study_vs_run.py [--shape sphere|box] [--seeds 1 2 3 ...] [--lab]

--lab draws what an interface and a room bring too (44.1, 48 or 96 kHz, blocks that are not powers of two,
latency, 30-45 dB SPL of background noise, mic self-noise, gain spread: arrangements.random_rig(lab=True)),
and each row gives calibrate's estimation error by the discrepancy principle alone as well (the rule of
lambda auto before issue 28, identified again from the same stages), beside that of lambda auto.

Spheres take seconds (the exact series); a box's scene is a BEM run over the calibration grid (minutes).
Prints, per case: the study's reduction at the error mics and estimation error (lambda by calibrate's rule)
beside the run's truth (the scattered field at the outer mics, last 5 s) and the calibration's estimation
error.
"""

import argparse
import atexit
import json
import shutil
import tempfile
import time
from pathlib import Path

import yaml


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shape", choices=("sphere", "box"), default="sphere")
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(1, 13)))
    ap.add_argument("--lab", action="store_true", help="draw the rates, blocks, latency, noise and gains too")
    args = ap.parse_args()
    from anc_audio import monitor, study
    from anc_audio import rig as rigs
    from anc_audio.arrangements import random_rig
    from anc_audio.backends import open_backend
    from anc_audio.calibration import calibrate, paths

    tmp = Path(tempfile.mkdtemp(prefix="anc-audio-study-vs-run-"))

    atexit.register(shutil.rmtree, tmp, True)  # its calibrations are GBs: never left behind
    for seed in args.seeds:
        d = random_rig(seed, shape=args.shape, lab=args.lab)
        path = tmp / f"{d['name']}.yaml"
        path.write_text(yaml.safe_dump(d))
        r = rigs.load(path)
        t0 = time.perf_counter()
        s = study.run_case(study.Case(r, r.control.frequency_hz))
        cal = calibrate(r, open_backend(r), tmp / f"cal-{d['name']}", figures=False, say=lambda line: None)
        res = monitor.run(r, open_backend(r), cal, duration_s=30.0, before_s=4.0, display=False)
        red = res.summary["reduction_db"]
        print(json.dumps({
            "name": d["name"], "arrangement": d["description"],
            "primary": "point" if "point" in d["scene"]["primary"] else "plane wave",
            "study_reduction_db": round(s["reduction_db"]["error_sensors_mean"], 2),
            "truth_reduction_db": _round(red.get("truth_mean")),
            "measured_reduction_db": _round(red.get("measured_mean")),
            "study_estimation_error": round(s["estimation_error"], 4),
            "calibrate_estimation_error": round(cal.estimation_error, 4), "lambda_rule": s["lambda_rule"],
            "calibrate_estimation_error_discrepancy": round(paths.from_stages(
                cal.rig, cal.stages["present"], cal.stages["removed"], "discrepancy").estimation_error, 4),
            "calibrate_over_study": round(cal.estimation_error / s["estimation_error"], 3),
            "warnings": s["warnings"], "state": res.summary["state"], "reason": res.summary["reason"],
            "seconds": round(time.perf_counter() - t0, 1)}), flush=True)


def _round(v):
    return None if v is None else round(v, 2)  # (no truth once the watchdog cut a diverging run)


if __name__ == "__main__":
    main()
