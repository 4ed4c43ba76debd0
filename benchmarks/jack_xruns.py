"""xruns of the simulated interface through JACK, and whose they are.

    .venv/bin/python benchmarks/jack_xruns.py [--minutes 10] [--period 256] [--json FILE]

Starts its own JACK server (``jackd -n anc-audio-bench -R -d dummy``, never the default one), runs
``anc-audio sim-jack paper-config3`` on it and, in this process, a sounddevice stream on that device
(every input recorded into a ring, noise on every output, as calibration and run do), for `--minutes`.
Then it reports the xruns JACK counted, whose they were by jackd's own log (its dummy driver's timer
woken late, a client not finished), the periods sim-jack's worker played late, and, measured before,
how late this machine wakes a real-time thread (SCHED_FIFO, 1 ms sleeps) when nothing else runs: the
floor under any JACK client here.

It fails (exit status 1) when it did not measure what it says: fewer JACK periods than the minutes
imply, no callback, or sim-jack gone.
"""

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def wakeup_lateness(seconds):
    """Lateness (ms) of a SCHED_FIFO thread's 1 ms sleeps over `seconds`, in a thread of its own."""
    out = np.zeros(int(seconds * 1000))
    out.fill(0)

    def probe():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(80))
        except (AttributeError, OSError):
            pass
        t = time.monotonic()
        for i in range(len(out)):
            t += 0.001
            time.sleep(max(0.0, t - time.monotonic()))
            out[i] = time.monotonic() - t

    th = threading.Thread(target=probe)
    th.start()
    th.join()
    return out * 1e3


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--period", type=int, default=256, help="JACK period in frames (default 256)")
    ap.add_argument("--probe-s", type=float, default=30.0, help="seconds of the wake-up probe (default 30)")
    ap.add_argument("--json", help="write the figures there")
    args = ap.parse_args()

    lat = wakeup_lateness(args.probe_s)
    server = "anc-audio-bench"  # fixed: a server that dies unregistered is reclaimed by the next of its name
    env = {**os.environ, "JACK_DEFAULT_SERVER": server}
    os.environ["JACK_DEFAULT_SERVER"] = server  # before PortAudio starts in this process
    log = tempfile.NamedTemporaryFile("w+", suffix=".log", prefix="jackd-", delete=False)
    jackd = subprocess.Popen(["jackd", "-n", server, "-R", "-P", "70", "-d", "dummy", "-r", "48000", "-p",
                              str(args.period)], stdout=log, stderr=subprocess.STDOUT)
    time.sleep(2.0)
    sim = subprocess.Popen([sys.executable, "-m", "anc_audio", "sim-jack", "paper-config3", "--no-noise", "--name",
                            "anc-sim-bench"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True, env=env, cwd=ROOT)
    try:
        line = sim.stdout.readline()
        if "ready" not in line:
            raise SystemExit(f"sim-jack did not start: {line}{sim.stdout.read()}")
        sys.path.insert(0, str(ROOT))
        from anc_audio.backends.soundcard import SoundcardBackend
        from anc_audio.backends.stream import no_stalls, prefault
        from anc_audio.cli import load_rig

        backend = SoundcardBackend(load_rig("paper-config3"), device="anc-sim-bench")
        ring = np.zeros((48000, backend.inputs), np.float32)
        noise = (0.05 * np.random.default_rng(0).standard_normal((48000, backend.outputs))).astype(np.float32)
        prefault(ring)
        state = {"pos": 0, "xruns": 0, "late_ms": 0.0}

        def callback(indata, outdata, frames, t, status):
            if status.input_overflow or status.output_underflow:
                state["xruns"] += 1
            p = state["pos"] % (48000 - frames)
            ring[p:p + frames] = indata
            outdata[:] = noise[p:p + frames]
            state["pos"] += frames

        done = threading.Event()
        stream = backend.stream(callback, finished_callback=done.set)
        t0 = time.monotonic()
        with no_stalls(), stream:
            while time.monotonic() - t0 < 60 * args.minutes and not done.is_set():
                time.sleep(0.5)
        wall = time.monotonic() - t0
        import sounddevice

        sounddevice._terminate()  # before the server goes: PortAudio asserts at exit on a server gone first
        sim.stdin.write("quit\n")
        sim.stdin.flush()
        tail = sim.stdout.read().strip().splitlines()[-1]
        sim.wait(10)
    finally:
        if sim.poll() is None:
            sim.kill()
        jackd.terminate()
        jackd.wait()
    text = Path(log.name).read_text(errors="replace")
    m = re.match(r"(\d+) periods simulated, (\d+) JACK xruns, (\d+) periods late", tail)
    if m is None:
        raise SystemExit(f"sim-jack did not report: {tail}")
    periods, jack_xruns, late = map(int, m.groups())
    expected = wall * 48000 / args.period
    res = {
        "minutes": wall / 60, "period_frames": args.period, "periods": periods,
        "jack_xruns": jack_xruns, "portaudio_xruns": state["xruns"], "sim_late_periods": late,
        "driver_late": len(re.findall(r"JackTimedDriver::Process XRun", text)),
        "not_finished": {c: n for c in sorted(set(re.findall(r"client = (.+?) was not finished", text)))
                         for n in [len(re.findall(rf"client = {re.escape(c)} was not finished", text))]},
        "wakeup_lateness_ms": {"median": float(np.median(lat)), "p999": float(np.percentile(lat, 99.9)),
                               "max": float(lat.max()), "over_5ms": int((lat > 5).sum()),
                               "seconds": args.probe_s},
        "jackd_log": log.name,
    }
    print(json.dumps(res, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    if periods < 0.95 * expected or state["pos"] == 0:
        raise SystemExit(f"measured {periods} JACK periods and {state['pos']} frames in {wall:.0f} s, expected "
                         f"{expected:.0f} periods: the measurement did not run")


if __name__ == "__main__":
    main()
