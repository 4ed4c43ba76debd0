"""The FELMS's products packed or through OpenBLAS, block by block (issue 33, part 1): one process, in turn.

For each of the paper's configurations and each block (frames per callback), `anc-audio bench`'s controller
case (the whole per-block work, adapting, one thread) with the two large products through the packed path
matrices (:mod:`anc_audio.dsp.gemm`) and through OpenBLAS, alternately, --rounds times: the medians of each and
of the rounds' ratios (BLAS over packed), so that a shared machine's drift meets both. BLAS is what the FELMS
ran before the packed tile took every block (and what it runs on a core without AVX2). Every case must end
adapting with its filters moved (the bench's own check), or the benchmark fails.

    python benchmarks/block_products.py [--blocks 64,256,1280] [--rounds 3] [--markdown FILE]
"""

import argparse
from pathlib import Path

import numpy as np

from anc_audio import bench
from anc_audio.cli import load_rig
from anc_audio.dsp import gemm


def case(rig, block, packed):
    """The bench's controller case of `rig` at `block` frames, its products packed or not."""
    real = gemm.suits_host
    gemm.suits_host = (lambda: True) if packed else (lambda: False)
    try:
        c = bench.controller_case(bench.case_rig(rig, taps=32, blocksize=block), repeats=5, numpy_samples=5)
    finally:
        gemm.suits_host = real
    if c["products"] != ("packed" if packed else "blas") or c["state_after"] != "adapting":
        raise SystemExit(f"{rig.name} at {block}: ran {c['products']}, ended {c['state_after']}")
    return c["core_fraction"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rigs", default=",".join(bench.PAPER_RIGS))
    ap.add_argument("--blocks", default="64,128,256,512,1280")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--markdown")
    args = ap.parse_args()
    if not gemm.suits_host():
        raise SystemExit("this core has no AVX2 and FMA: the FELMS runs OpenBLAS here, packed products are not used")
    blocks = [int(b) for b in args.blocks.split(",")]
    lines = ["| rig | block | packed, core | OpenBLAS, core | OpenBLAS / packed |", "|---|---|---|---|---|"]
    for name in args.rigs.split(","):
        rig = load_rig(name)
        for block in blocks:
            runs = [(case(rig, block, True), case(rig, block, False)) for _ in range(args.rounds)]
            p, b = np.median([r[0] for r in runs]), np.median([r[1] for r in runs])
            ratio = np.median([r[1] / r[0] for r in runs])
            lines.append(f"| {name} | {block} | {p:.3f} | {b:.3f} | {ratio:.1f} |")
            print(lines[-1], flush=True)
    table = "\n".join(lines) + "\n"
    print(table)
    if args.markdown:
        Path(args.markdown).write_text(table)


if __name__ == "__main__":
    main()
