"""A healthy run through JACK must not warn: the calibration's health over a long run on the real PortAudio path.

    .venv/bin/python benchmarks/jack_health.py [--minutes 10] [--rig paper-config3-broadband]

Starts its own JACK server (``jackd -n anc-audio-health -R -d dummy``, never the default one), runs
``anc-audio sim-jack`` for a bundled rig (default paper-config3; short sweeps, more retakes) on it, calibrates
through the sound-card backend (the body moved by sim-jack's stdin commands when calibrate asks), then runs for
`--minutes`.
Prints the JSON's health, faults, xruns and reductions; fails (exit status 1) on a health warning, a fault,
or a run that did not end adapting.
"""

import argparse
import atexit
import json
import os
import subprocess
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SERVER = "anc-audio-health"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--rig", default="paper-config3", help="a bundled rig sharing the shipped scene")
    args = ap.parse_args()
    os.environ["JACK_DEFAULT_SERVER"] = SERVER  # before PortAudio or libjack load in this process
    import yaml

    from anc_audio import monitor
    from anc_audio import rig as rigs
    from anc_audio.backends.soundcard import SoundcardBackend
    from anc_audio.calibration import calibrate

    tmp = Path(tempfile.mkdtemp(prefix="anc-audio-jack-health-"))

    atexit.register(shutil.rmtree, tmp, True)  # its calibrations are GBs: never left behind
    jackd = subprocess.Popen(["jackd", "-n", SERVER, "-R", "-d", "dummy", "-r", "48000", "-p", "256"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(2)
    data = yaml.safe_load((ROOT / "rigs" / f"{args.rig}.yaml").read_text())
    data["calibration"] = {"sweep_s": 1.0, "tail_s": 0.3, "retakes": 6}
    path = tmp / "config3-jack.yaml"
    path.write_text(yaml.safe_dump(data))
    os.symlink(ROOT / "rigs" / "cache", tmp / "cache")  # the shipped scene
    rig = rigs.load(path)
    sim = subprocess.Popen([sys.executable, "-m", "anc_audio", "sim-jack", str(path), "--name", "anc-sim-health"],
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        if "ready" not in sim.stdout.readline():
            sys.exit("sim-jack did not start")
        sim.stdout.readline()

        def prompt(message):
            sim.stdin.write(("remove" if "Remove" in message else "insert") + "\n")
            sim.stdin.flush()
            sim.stdout.readline()

        backend = SoundcardBackend(rig, device="anc-sim-health")
        cal = calibrate(rig, backend, tmp / "cal", prompt=prompt, figures=False, say=lambda line: None)
        prompt("Put the body back")
        res = monitor.run(rig, backend, cal, duration_s=60.0 * args.minutes, display=False, out_dir=tmp / "runs")
    finally:
        sim.stdin.write("quit\n")
        sim.stdin.flush()
        sim.wait(10)
    s = res.summary
    out = {k: s[k] for k in ("health", "faults", "xruns", "state", "reason", "reduction_db")}
    print(json.dumps(out, indent=1, default=str))
    print(sim.stdout.read().strip().splitlines()[-1])
    # (frozen at the end by an xrun's 0.1 s hold is adapting all the same)
    bad = s["health"]["warnings"] or s["faults"] or not (s["state"] == "adapting" or (
        s["state"] == "frozen" and "xrun" in s["reason"]))
    jackd.terminate()
    jackd.wait(10)
    os._exit(1 if bad else 0)  # past PortAudio's clean-up, which asserts once its JACK server is gone


if __name__ == "__main__":
    main()
