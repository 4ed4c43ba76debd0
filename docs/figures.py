"""Makes the README's figure again from the demo's own: ``python docs/figures.py``.

Runs ``anc-audio demo --fast --no-display`` in a fresh folder (it calibrates paper-config3 on the loopback
simulator, then runs the controller 40 s), checks that the run converged and reduced the scattered noise,
and copies its ``run.png`` (the estimated error over time, and the scattered field at every outer mic
without and with control) to docs/_static/demo-run.png, with the figures it shows in demo-run.json.
"""

import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main():
    anc = Path(sys.executable).with_name("anc-audio")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        subprocess.run([str(anc), "demo", "--fast", "--no-display", "--out", str(tmp / "run"),
                        "--json", str(tmp / "run.json")], cwd=tmp, check=True)
        summary = json.loads((tmp / "run.json").read_text())
        red = summary["reduction_db"]
        if summary["state"] != "adapting" or not red.get("measured_mean") or red["measured_mean"] < 10:
            raise SystemExit(f"the demo did not control (state {summary['state']}, reduction {red}): "
                             "the figure is not replaced")
        shutil.copyfile(summary["figure"], HERE / "_static" / "demo-run.png")
        keep = {k: red[k] for k in ("measured_mean", "measured_min", "truth_mean", "optimum_mean") if k in red}
        (HERE / "_static" / "demo-run.json").write_text(json.dumps({"rig": summary["name"], "reduction_db": keep},
                                                                   indent=1) + "\n")
    print(f"wrote {HERE / '_static' / 'demo-run.png'}: {keep}")


if __name__ == "__main__":
    main()
