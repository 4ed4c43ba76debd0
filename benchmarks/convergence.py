"""converged_after_s of felms and preconditioned on sphere rigs of other counts and tones (issue 15.3).

    .venv/bin/python benchmarks/convergence.py

Calibrates each rig (the sphere series: seconds) into a temporary folder and runs it 40 s, as fast as the CPU
allows, with each algorithm; prints one JSON line per rig: [converged_after_s, truth dB, state]. Fails (exit
status 1) when a run did not end adapting: its figure would not be a convergence time.
"""

import copy
import json
import pathlib
import sys
import tempfile

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "tests"))
from conftest import SPHERE_RIG  # noqa: E402 - the tests' sphere rig

from anc_audio import monitor  # noqa: E402
from anc_audio import rig as rigs  # noqa: E402
from anc_audio.backends import open_backend  # noqa: E402
from anc_audio.calibration import calibrate, store  # noqa: E402

tmp = pathlib.Path(tempfile.gettempdir()) / "anc-audio-convergence"
tmp.mkdir(exist_ok=True)
cases = [  # name, inner, actuators, outer, f0, radius
    ("s8-6-8-200", 8, 6, 8, 200.0, 0.3),
    ("s16-12-16-280", 16, 12, 16, 280.0, 0.4),
    ("s24-18-24-350", 24, 18, 24, 350.0, 0.5),
    ("s40-30-30-250", 40, 30, 30, 250.0, 0.5),
]
rows = []
for name, n_i, A, m_o, f0, R in cases:
    d = copy.deepcopy(SPHERE_RIG)
    d["name"] = name
    d["channels"] = {"inner": [f"1-{n_i}"], "outer": [f"{n_i + 1}-{n_i + m_o}"], "reference": n_i + m_o + 1,
                     "actuators": [f"1-{A}"], "primary": A + 1}
    d["control"] = {"frequency_hz": f0, "rate_hz": 1200, "taps": 6, "update": 16}
    d["scene"]["body"]["radius"] = R
    d["scene"]["inner"] = {"arc": {"radius": R + 0.1, "count": n_i, "start_deg": -70, "stop_deg": 70}}
    d["scene"]["actuators"] = {"arc": {"radius": R + 0.5, "count": A, "start_deg": -60, "stop_deg": 60}}
    d["scene"]["outer"] = {"arc": {"radius": R + 1.2, "count": m_o, "start_deg": -70, "stop_deg": 70}}
    d["calibration"] = {"sweep_s": 1.0, "tail_s": 0.3}
    out = {"rig": name}
    for alg in ("felms", "preconditioned"):
        d["control"]["algorithm"] = alg
        rig = rigs.from_dict(d, str(tmp / f"{name}.yaml"))
        be = open_backend(rig, cache_dir=tmp)
        cal_dir = tmp / f"cal-{name}"
        try:
            cal = store.load(cal_dir, rig)
        except Exception:  # noqa: BLE001 - not calibrated yet (or for another rig): calibrate
            cal = calibrate(rig, be, cal_dir, figures=False, say=lambda l: None)
        res = monitor.run(rig, be, cal, duration_s=40.0, before_s=3.0, display=False)
        s = res.summary
        out[alg] = (round(s["converged_after_s"], 2), round(s["reduction_db"]["truth_mean"], 2), s["state"])
        if s["state"] != "adapting":
            sys.exit(f"{name} {alg}: the run ended {s['state']!r} ({s['reason']}), not adapting")
    print(json.dumps(out), flush=True)
