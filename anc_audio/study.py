"""The paper's numerical study (section 3): what an arrangement can do, before anything is built.

For a rig and a frequency, from the scene's exact fields:

1. G identified from the actuators' fields as in section 2.2 (Tikhonov), lambda chosen as `calibrate`
   will choose it by default: the discrepancy principle against the noise the rig's calibration will
   measure (:mod:`anc_audio.calibration.noise`), or as asked;
2. the estimation error of the primary's scattered field at the outer mics;
3. the optimal control of the *estimated* scattered field e = G p + H_i u at the
   outer (error) mics, H = G H_p + H_i, with optional effort weighting;
4. the true result: the primary's scattered field plus the total field of the
   actuators (body present), at the error mics, in the far field on a sphere
   of radius 10 lambda (a grid of directions and the planes z = 0 and y = 0),
   and in the near field at R = 3 m in the plane z = 0.

Reductions are in dB, positive = quieter; a mean is the ratio of summed
energies (the level of the whole set), a min is the worst single point.
"""

from dataclasses import dataclass

import numpy as np

from .acoustics import source_model
from .acoustics.scene import Scatterer, mesh_size, spec_from_rig
from .calibration.separation import uncertainty_ratio
from .calibration.identify import estimation_error, identify, lambda_rule
from .calibration.noise import noise_norm
from .control.evaluate import reduction_db
from .control.optimum import DEFAULT_EFFORT, optimal_control, residual
from .geometry import direction

GRID_STEP_DEG = 5.0
# The far-field minimum is sought between the grid's directions too: patches of
# REFINE_POINTS x REFINE_POINTS directions spanning one grid step either side of the
# REFINE_WORST worst grid directions (distinct nulls, at least two steps apart).
REFINE_WORST = 4
REFINE_POINTS = 11
PLANE_STEP_DEG = 2.0
NEAR_FIELD_RADIUS_M = 3.0
FAR_FIELD_WAVELENGTHS = 10.0
# DEFAULT_EFFORT (control/optimum.py) weights the optimal control's effort relative to
# s_max(H)^2. The paper regularised the secondary matrix where it was ill-conditioned; with
# none, configuration (1)'s H (324 x 302) drives the actuators to 1e6 times the primary and the
# true field up by 60 dB, because the optimum exploits the small mismatch between G H_p and the
# true scattering of the actuators.


ESTIMATION_WARN = 0.5  # G's error on the primary's scattered field over this: control of the estimate does little
CONDITION_WARN = 1e4  # T_in's weakest mode this far under its strongest (-80 dB) is below any measurement's noise


def arrangement_warnings(rig, spec, frequency_hz, condition, estimation=None):
    """One line per reason the arrangement cannot identify G well, each saying what to change: fewer
    loudspeakers than inner mics (each row of G has more unknowns than the loudspeakers give equations), an
    ill-conditioned T_in, a mic nearer the surface than the BEM's elements there resolve, and, whatever the
    reason, an estimation error of the primary's scattered field over ESTIMATION_WARN."""
    sc = rig.scene
    n_in, n_act = len(sc.inner), len(sc.actuators)
    out = []
    if estimation is not None and estimation > ESTIMATION_WARN:
        out.append(f"G estimates the primary's scattered field with an error of {100 * estimation:.0f} % (over "
                   f"{100 * ESTIMATION_WARN:.0f} %): control of that estimate can take little of the real one away; "
                   f"put more inner mics nearer the body (a third of a wavelength apart at most), or loudspeakers "
                   f"around more of it")
    if n_act < n_in:
        out.append(f"{n_act} loudspeakers for {n_in} inner mics: each row of G has {n_in} unknowns and {n_act} "
                   f"equations, so the estimate rests on the regularisation (lambda); add loudspeakers, or use "
                   f"at most {n_act} inner mics")
    if condition > CONDITION_WARN:
        out.append(f"T_in's condition number is {condition:.3g} (over {CONDITION_WARN:g}): its weakest modes are "
                   f"below any measurement's noise; spread the loudspeakers around the body, or move the inner "
                   f"mics where the loudspeakers' fields differ")
    if spec.solver == "bem":
        mics = np.concatenate([sc.inner, sc.outer])
        h = mesh_size(spec, frequency_hz, mics)
        d = spec.body.distance(mics)
        near = np.flatnonzero(d < h)
        if near.size:
            names = [f"{'inner' if i < n_in else 'outer'} {(list(rig.channels.inner) + list(rig.channels.outer))[i]}"
                     for i in near[:3]]
            more = f" and {near.size - 3} more" if near.size > 3 else ""
            out.append(f"{', '.join(names)}{more} {'is' if near.size == 1 else 'are'} {1e3 * d[near].min():.0f} mm "
                       f"from the surface, nearer than its {1e3 * h:.0f} mm elements resolve (the mesh is capped "
                       f"at its size): the fields there are not accurate; move them out to {1e3 * h:.0f} mm or more")
    return out


@dataclass(frozen=True)
class Case:
    """One job of a study: a rig at a frequency, with its options (picklable)."""

    rig: object
    frequency_hz: float
    lam: object = "auto"  # 'auto' (calibrate's rule), 'none', 'gcv' or a number relative to s_max(T_in)
    effort: float = DEFAULT_EFFORT
    inner_subset: int = 0  # also evaluate with this many inner mics (0: no)


def far_field_directions(step_deg=GRID_STEP_DEG):
    """Cell-centred (azimuth, elevation) grid in degrees and its unit vectors."""
    el = np.arange(-90 + step_deg / 2, 90, step_deg)
    az = np.arange(0, 360, step_deg)
    A, E = np.meshgrid(az, el)
    return A, E, np.stack([direction(a, e) for a, e in zip(A.ravel(), E.ravel())])


def refined_directions(A, E, dirs, per_point, step_deg=GRID_STEP_DEG, worst=REFINE_WORST, n=REFINE_POINTS):
    """Unit vectors on fine patches around the `worst` distinct minima of `per_point` on the grid.

    A, E, dirs: the grid of :func:`far_field_directions`; per_point: a value per direction.
    """
    az, el = np.ravel(A), np.ravel(E)
    chosen = []
    for i in np.argsort(per_point):
        if all(dirs[i] @ dirs[j] < np.cos(np.radians(2 * step_deg)) for j in chosen):
            chosen.append(i)
        if len(chosen) == worst:
            break
    offsets = np.linspace(-step_deg, step_deg, n)
    return np.stack([direction(az[i] + da, np.clip(el[i] + de, -90.0, 90.0))
                     for i in chosen for de in offsets for da in offsets])


def plane_points(plane, radius, step_deg=PLANE_STEP_DEG):
    """Points on a circle of `radius` in the plane 'z0' (azimuth) or 'y0' (angle from +x towards +z)."""
    t = np.radians(np.arange(0, 360, step_deg))
    if plane == "z0":
        return np.stack([np.cos(t), np.sin(t), 0 * t], axis=1) * radius
    return np.stack([np.cos(t), 0 * t, np.sin(t)], axis=1) * radius


def spread_subset(points, count):
    """Indices of `count` points spread over the set (farthest-point sampling from the first)."""
    points = np.asarray(points)
    chosen = [0]
    dist = np.linalg.norm(points - points[0], axis=1)
    while len(chosen) < count:
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(points - points[nxt], axis=1))
    return np.sort(chosen)


def run_case(case):
    """Evaluate one :class:`Case`; returns a plain dict (see docs/commands/study.md for its keys)."""
    rig, f = case.rig, float(case.frequency_hz)
    spec = spec_from_rig(rig)
    sc = rig.scene
    n_in, n_out, n_act = len(sc.inner), len(sc.outer), len(sc.actuators)
    c = spec.speed_of_sound
    lam_m = c / f
    receivers = np.asarray(spec.receivers)[:n_in + n_out]  # the mics (not a reference mic)
    body = Scatterer(spec, f, receivers)
    src = spec.sources
    scattered, removed = body.fields(receivers, src)  # removed: the free field, and the cabinets' scattering
    present = removed + scattered
    T_in, S_out = present[:n_in, :n_act], scattered[n_in:, :n_act]
    H_i, H_p = removed[n_in:, :n_act], present[:n_in, :n_act]
    p_prim, s_prim = present[:n_in, n_act], scattered[n_in:, n_act]

    noise = noise_norm(rig, f) if case.lam == "auto" else None  # what calibrate will measure, for its rule
    separation = {"method": rig.calibration.separation}
    if separation["method"] == "in_situ":  # G and H_i from the source model's direct field, as calibrate has them
        model = removed * source_model.factors(spec, source_model.draw(sc, n_act + 1, n_in + n_out), 2 * np.pi * f / c,
                                               n_in + n_out)
        separation["estimation_error_removal"] = estimation_error(identify(T_in, S_out, case.lam, noise).G, p_prim,
                                                                  s_prim)
        separation["uncertainty_ratio"] = float(uncertainty_ratio(
            [f], present[None, n_in:, :n_act], model[None, n_in:, :n_act], rig.calibration.model_tolerance, c)[0])
        S_out, H_i = present[n_in:, :n_act] - model[n_in:, :n_act], model[n_in:, :n_act]

    def evaluate(rows):
        ident = identify(T_in[rows], S_out, case.lam, noise)
        est = estimation_error(ident.G, p_prim[rows], s_prim)
        est_none = estimation_error(identify(T_in[rows], S_out, "none").G, p_prim[rows], s_prim)
        e_prim = ident.G @ p_prim[rows]
        H = ident.G @ H_p[rows] + H_i
        u = optimal_control(H, e_prim, case.effort)
        return ident, est, est_none, e_prim, H, u

    ident, est, est_none, e_prim, H, u = evaluate(np.arange(n_in))
    true_out = s_prim + present[n_in:, :n_act] @ u
    red_mic, red_mean = reduction_db(s_prim, true_out)
    red_min = float(red_mic.min())

    def controlled(pts):
        """Scattered field of the primary, and the residual with control, at `pts` (one solve of both)."""
        weights = np.zeros((len(src), 2), complex)
        weights[n_act, 0] = 1.0
        weights[:n_act, 1] = u
        sc_w, removed_w = body.fields(pts, src, weights)
        return sc_w[:, 0], sc_w[:, 0] + sc_w[:, 1] + removed_w[:, 1]

    def in_room(pts):
        """Which of the points the sound reaches: over a floor, those above it; before a wall, its room's side."""
        keep = np.ones(len(pts), bool)
        if spec.floor is not None:
            keep &= pts[:, 2] >= spec.floor.z
        if spec.body.shape == "wall":
            keep &= spec.body.wall.height(pts) >= 0
        return keep

    def above(pts):
        return pts[in_room(pts)]

    # far field, planes, near field
    A, E, dirs = far_field_directions(GRID_STEP_DEG)
    R = FAR_FIELD_WAVELENGTHS * lam_m
    sphere_up = above(dirs * R)
    groups = {"sphere": sphere_up, "plane_z0": above(plane_points("z0", R)), "plane_y0": above(plane_points("y0", R)),
              "near_z0": above(plane_points("z0", NEAR_FIELD_RADIUS_M))}
    before, after = controlled(np.concatenate(list(groups.values())))
    fields, start = {}, 0
    for name, p in groups.items():
        fields[name] = (before[start:start + len(p)], after[start:start + len(p)])
        start += len(p)
    reds = {}  # (mean, min, per point)
    for name, (b, a) in fields.items():
        per, mean = reduction_db(b, a)
        reds[name] = (mean, float(per.min()), per)
    # the minimum between the grid's directions: around its worst ones
    per_dir = np.full(len(dirs), np.inf)  # a direction under the floor (behind a wall) is never among the worst
    per_dir[in_room(dirs * R)] = reds["sphere"][2]
    fine_pts = above(refined_directions(A, E, dirs, per_dir, GRID_STEP_DEG) * R)
    fine = float(reduction_db(*controlled(fine_pts))[0].min()) if len(fine_pts) else np.inf
    out = {
        "name": rig.name,
        "frequency_hz": f,
        "counts": {"inner": n_in, "outer": n_out, "actuators": n_act},
        "elements": body.elements,
        "lambda": ident.lam,
        "lambda_rule": lambda_rule(T_in, S_out, case.lam, noise),
        "noise_norm": noise,
        "lambda_relative": ident.lam / ident.singular_values[0],
        "condition_T_in": ident.condition,
        "estimation_error": est,
        "estimation_error_unregularized": est_none,
        "control_error": residual(H, e_prim, u),
        "reduction_db": {
            "error_sensors_mean": red_mean, "error_sensors_min": red_min,
            "farfield_mean": reds["sphere"][0], "farfield_min": min(reds["sphere"][1], fine),
            "farfield_min_grid": reds["sphere"][1],
            # the paper's Fig. 8 reading ("the scales are dramatically different"): how far below the
            # uncontrolled pattern's maximum the controlled field stays, in its loudest direction
            "farfield_below_peak_min": float(20 * np.log10(np.abs(fields["sphere"][0]).max()
                                                           / max(np.abs(fields["sphere"][1]).max(), 1e-300))),
            "plane_z0_mean": reds["plane_z0"][0], "plane_z0_min": reds["plane_z0"][1],
            "plane_y0_mean": reds["plane_y0"][0], "plane_y0_min": reds["plane_y0"][1],
            "near_z0_mean": reds["near_z0"][0], "near_z0_min": reds["near_z0"][1],
        },
        "per_mic": {"scattered_pa": np.abs(s_prim), "estimated_pa": np.abs(e_prim),
                    "controlled_pa": np.abs(true_out), "reduction_db": red_mic},
        "field": {name: {"before_pa": np.abs(b), "after_pa": np.abs(a)} for name, (b, a) in fields.items()},
        "grid_deg": {"azimuth": A, "elevation": E, "in_room": in_room(dirs * R).reshape(A.shape)},
        "farfield_radius_m": R,
        "warnings": arrangement_warnings(rig, spec, f, ident.condition, est),
        "separation": separation,
    }
    if "estimation_error_removal" in separation:  # the estimate above is the in-situ one's, against the truth
        separation["estimation_error_in_situ"] = est
    if case.inner_subset:
        rows = spread_subset(sc.inner, case.inner_subset)
        _, est_sub, _, _, _, _ = evaluate(rows)
        out["subset"] = {"inner": int(case.inner_subset), "estimation_error": est_sub,
                         "ratio_to_full": est_sub / est}
    return out


def run(cases, executor=None):
    """Evaluate cases, in parallel through `executor` when given; results in the order of `cases`."""
    if executor is None:
        return [run_case(c) for c in cases]
    return list(executor.map(run_case, cases))
