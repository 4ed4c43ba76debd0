"""Real-time factor of the loopback simulator on one core.

    .venv/bin/python benchmarks/simulator.py [RIG ...] [--seconds S] [--repeats N]
"""

import os

for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[var] = "1"  # one core: set before numpy and numba load

import argparse  # noqa: E402

from anc_audio.bench import simulator_realtime_factor  # noqa: E402
from anc_audio.cli import load_rig  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("rig", nargs="*", default=["paper-config3"])
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--repeats", type=int, default=7)
    args = p.parse_args()
    for name in args.rig:
        r = load_rig(name)
        res = simulator_realtime_factor(r, args.seconds, args.repeats)
        runs = ", ".join(f"{x:.1f}" for x in res["runs"])
        print(f"{r.name}: {r.device.samplerate_hz} Hz, block {res['blocksize']}, "
              f"{len(r.channels.inner) + len(r.channels.outer)} mics x "
              f"{len(r.channels.actuators) + 1} sources: real-time factor {res['median']:.1f} "
              f"(median of {len(res['runs'])}: {runs}); {res['us_per_block']:.0f} us per block")


if __name__ == "__main__":
    main()
