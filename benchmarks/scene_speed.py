"""A scene's BEM computed two ways in one run: bempp-cl's operators one frequency per job (the method before
issue 30) and the fused assembly of the frequencies that share a mesh; their speed and their difference.

    .venv/bin/python benchmarks/scene_speed.py [RIG] [--every N] [--refine R] [--json FILE]

Both run in the same process pool (one single-threaded worker per core) on the same frequencies (every Nth of
the rig's grid; all by default). `max_relative_error` is the largest, over the frequencies, of
||T_new - T_old|| / ||T_old|| for the present transfer matrix, and the same for its scattered part
(present minus removed: the part the BEM computes; `max_relative_error_scattered`). Beside them, the BEM's
own discretisation error: the scattered part at the top, three quarters and half of those frequencies against a
mesh R times finer (1.5 by default), `discretisation_error`. The benchmark fails (exit 1) when the two methods
differ by more than 1e-3 or the new one is not faster.
"""

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np

from anc_audio.acoustics import bem, scene
from anc_audio.cli import load_rig


def _old_job(args):
    """Today's method before the fused assembly: one frequency, bempp-cl's weak forms, over a floor the whole
    mesh (the body and its image) without its mirror symmetry."""
    spec, f = args
    pts = np.asarray(spec.receivers, float)
    verts, elems, order, fixed = scene.bem_mesh(spec, f, pts)
    k = 2 * np.pi * f / spec.speed_of_sound
    body = scene.Scatterer(spec, f, pts, bem.BemSolver(verts, elems, k, potential_order=order, floor=spec.floor,
                                                       assembly="bempp", fixed=fixed, symmetric=False))
    return np.add(*body.fields(pts, spec.sources))


def _warm(_):
    """Both methods compiled in a worker (bempp-cl's operators, the fused kernels), off the clock."""
    from anc_audio.acoustics.sources import Source
    from anc_audio.geometry import Body

    spec = scene.SceneSpec(Body("box", (0.3, 0.2, 0.2)), "bem", (Source("point", (1.0, 0.0, 0.0)),),
                           ((0.5, 0.0, 0.0),), 343.0)
    _old_job((spec, 200.0))
    scene.transfers_at(spec, [200.0, 210.0])
    time.sleep(2.0)  # the other workers take the other warm-ups


def _relative(new, old):
    return float(max(np.linalg.norm(n - o) / np.linalg.norm(o) for n, o in zip(new, old)))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("rig", nargs="?", default="paper-config3")
    p.add_argument("--every", type=int, default=1, help="every Nth frequency of the rig's grid (default 1: all)")
    p.add_argument("--refine", type=float, default=1.5, help="the finer mesh of the discretisation error")
    p.add_argument("--json", metavar="FILE")
    args = p.parse_args()
    rig = load_rig(args.rig)
    spec = scene.spec_from_rig(rig)
    if spec.solver != "bem":
        sys.exit(f"{rig.name}: its scene has no BEM ({spec.solver}): nothing to time")
    freqs = scene.frequency_grid(rig.scene.band_hz, rig.scene.frequency_step_hz)[::args.every]
    with scene.process_pool() as pool:
        list(pool.map(_warm, range(2 * (os.cpu_count() or 1))))
        t0 = time.perf_counter()
        old = np.stack(list(pool.map(_old_job, [(spec, float(f)) for f in freqs[np.argsort(-freqs)]])))
        old = old[np.argsort(np.argsort(-freqs))]
        t_old = time.perf_counter() - t0
        t0 = time.perf_counter()
        new = scene.compute(spec, freqs, executor=pool)
        t_new = time.perf_counter() - t0
    if not np.all(new.elements > 0):
        sys.exit("the new method solved no BEM: it did not time what it claims")
    removed = new.removed  # the free field (and the cabinets' scattering): the body's scattered part is above it
    err = _relative(new.present, old)
    err_s = _relative(new.present - removed, old - removed)
    picks = sorted({len(freqs) - 1, (3 * len(freqs)) // 4, len(freqs) // 2})  # the grid is ascending
    fine_spec = dataclasses.replace(spec, elements_per_wavelength=spec.elements_per_wavelength * args.refine)
    fine = scene.compute(fine_spec, freqs[picks])
    disc = [float(np.linalg.norm(new.present[i] - fine.present[n]) / np.linalg.norm(fine.present[n] - removed[i]))
            for n, i in enumerate(picks)]
    out = {
        "rig": rig.name, "frequencies": len(freqs), "every": args.every,
        "elements": [int(new.elements.min()), int(new.elements.max())],
        "seconds_old": round(t_old, 2), "seconds_new": round(t_new, 2), "speedup": round(t_old / t_new, 2),
        "jobs_new": len(scene.plan(spec, freqs)), "max_relative_error": err, "max_relative_error_scattered": err_s,
        "discretisation_error": {"refine": args.refine, "frequencies_hz": [float(freqs[i]) for i in picks],
                                 "elements_fine": [int(e) for e in fine.elements], "scattered": disc},
    }
    print(f"{rig.name}: {len(freqs)} frequencies, {out['elements'][0]}-{out['elements'][1]} elements: "
          f"bempp-cl per frequency {t_old:.1f} s, fused {t_new:.1f} s ({out['jobs_new']} jobs): "
          f"{out['speedup']:.1f} x; difference {err:.1e} (scattered part {err_s:.1e}); the BEM's discretisation "
          f"against a mesh {args.refine:g} x finer: " + ", ".join(f"{d:.1e} at {freqs[i]:g} Hz"
                                                                for d, i in zip(disc, picks)))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
    if err_s > 1e-3 or t_new >= t_old:
        sys.exit("FAILED: the fused assembly differs by more than 1e-3 or is not faster")


if __name__ == "__main__":
    main()
