"""What a lab's drift between the stages costs, and what an A-B-A calibration wins back, on a simulated rig.

Three rows on the same rig: a still lab; ``scene.between_stages`` with the two stages; the same drift with
``calibration.stages: [present, removed, present]``. Each row calibrates, runs for --seconds and prints one
JSON line: the estimation error (auto and unregularised), the reduction at the error mics (truth and measured,
mean and minimum) and, for A-B-A, what the repeat says of the drift. The scenes come from --cache (the
knocked mics' scene is computed once there: minutes for a BEM body).

    python benchmarks/lab_drift.py paper-config3 --minutes 10 --temperature 0.5 --offset 0.002 --gain 0.1
"""

import argparse
import copy
import json
import shutil
import tempfile
import time
from pathlib import Path

import yaml

def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rig", help="a bundled rig's name, or a rig file")
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--temperature", type=float, default=0.5, help="degC per move of the body")
    ap.add_argument("--offset", type=float, default=0.002, help="m: how far each mic may be knocked")
    ap.add_argument("--gain", type=float, default=0.1, help="dB per move of the body, at most")
    ap.add_argument("--seconds", type=float, default=40.0, help="each run's length")
    ap.add_argument("--cache", default=None, help="scene cache folder (default: the user's; the shipped scenes are "
                                                  "found wherever)")
    args = ap.parse_args()
    from anc_audio import monitor
    from anc_audio import rig as rigs
    from anc_audio.backends import open_backend
    from anc_audio.bundled import user_cache
    from anc_audio.calibration import calibrate
    from anc_audio.cli import resolve_rig

    cache = args.cache or user_cache()
    base = yaml.safe_load(Path(resolve_rig(args.rig)).read_text())
    drift = {"minutes": args.minutes, "temperature_c": args.temperature, "mic_offset_m": args.offset,
             "gain_db": args.gain}
    tmp = Path(tempfile.mkdtemp(prefix="anc-audio-lab-drift-"))
    try:
        for row, between, stages in (("still", None, ["present", "removed"]), ("drift", drift, ["present", "removed"]),
                                     ("drift A-B-A", drift, ["present", "removed", "present"])):
            d = copy.deepcopy(base)
            d["name"] = f"{base['name']}-{row.replace(' ', '-')}"
            if between:
                d["scene"]["between_stages"] = between
            d.setdefault("calibration", {})["stages"] = stages
            path = tmp / f"{d['name']}.yaml"
            path.write_text(yaml.safe_dump(d))
            rig = rigs.load(path)
            t0 = time.perf_counter()
            cal = calibrate(rig, open_backend(rig, cache_dir=cache), tmp / d["name"], figures=False,
                            say=lambda line: print(f"  {line}"))
            res = monitor.run(rig, open_backend(rig, cache_dir=cache), cal, duration_s=args.seconds,
                              before_s=5.0, display=False)
            red = res.summary["reduction_db"]
            if res.summary["state"] != "adapting" or red.get("truth_mean") is None:
                raise SystemExit(f"{row}: the run ended {res.summary['state']} ({res.summary['reason']}): "
                                 "no figure")
            print(json.dumps({
                "row": row, "between_stages": between, "stages": stages,
                "estimation_error": round(cal.estimation_error, 4),
                "estimation_error_unregularized": round(cal.estimation_error_unregularized, 4),
                **{k: round(red[k], 2) for k in ("truth_mean", "truth_min", "measured_mean", "measured_min")},
                "drift": None if cal.drift is None else {k: v for k, v in cal.drift.summary().items()
                                                         if k not in ("per_mic_db", "per_mic_deg")},
                "seconds": round(time.perf_counter() - t0, 1)}), flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
