"""PNG figures in the spirit of the paper's (matplotlib's object API: no screen needed, and no pyplot, so
that drawing them never switches the backend of a notebook or an application that imports anc-audio)."""

from pathlib import Path

import numpy as np

from .acoustics import cabinets

P_REF = 20e-6  # Pa
PLOT_POINTS = 20_000  # at most this many points on a run's line of the estimate's level


def _save(fig, path, dpi):
    """Save `fig` as the PNG `path` whole or not at all."""
    from .files import replacing

    with replacing(path) as tmp:
        fig.savefig(tmp, dpi=dpi)


def _db(p_pa):
    """Level in dB SPL of peak amplitudes (RMS = peak / sqrt 2)."""
    return 20 * np.log10(np.maximum(np.asarray(p_pa) / np.sqrt(2), 1e-12) / P_REF)


def study_figure(result, path):
    """One study case: error mics, polar plots (z = 0 and y = 0, far field; near field) and 3D directivity.

    Returns the path written.
    """
    import mpl_toolkits.mplot3d  # noqa: F401 - registers the 3d projection
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    fig = Figure(figsize=(16, 9))
    name, f = result["name"], result["frequency_hz"]
    fig.suptitle(f"{name} at {f:g} Hz: estimation error {100 * result['estimation_error']:.1f}%, "
                 f"control error {100 * result['control_error']:.2g}%, "
                 f"error mics {result['reduction_db']['error_sensors_mean']:.1f} dB quieter")

    ax = fig.add_subplot(2, 3, 1)
    pm = result["per_mic"]
    n = np.arange(1, len(pm["scattered_pa"]) + 1)
    ax.plot(n, _db(pm["scattered_pa"]), "o-", label="scattered, no control")
    ax.plot(n, _db(pm["estimated_pa"]), "d--", label="estimated (G p)")
    ax.plot(n, _db(pm["controlled_pa"]), "s-", label="with control")
    ax.set_xlabel("outer mic")
    ax.set_ylabel("dB SPL")
    ax.legend(fontsize=8)
    ax.grid(True)

    polar = [("plane_z0", 2, "far field, z = 0 (azimuth)"), ("plane_y0", 3, "far field, y = 0 (from +x to +z)"),
             ("near_z0", 4, "R = 3 m, z = 0")]
    for key, pos, title in polar:
        ax = fig.add_subplot(2, 3, pos, projection="polar")
        field = result["field"][key]
        t = np.radians(np.linspace(0, 360, len(field["before_pa"]), endpoint=False))
        levels = (_db(field["before_pa"]), _db(field["after_pa"]))
        ax.plot(t, levels[0], label="no control")
        ax.plot(t, levels[1], label="control")
        top = float(max(np.max(levels[0]), np.max(levels[1])))
        ax.set_rlim(max(top - 80, float(min(np.min(levels[0]), np.min(levels[1]))) - 3), top + 3)
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=7, loc="lower right")

    grid = result["grid_deg"]
    az, el = np.radians(grid["azimuth"]), np.radians(grid["elevation"])
    room = np.asarray(grid.get("in_room", np.ones(az.shape, bool)), bool)  # under a floor, behind a wall: none
    before, after = (np.zeros(az.shape) for _ in range(2))
    before[room], after[room] = result["field"]["sphere"]["before_pa"], result["field"]["sphere"]["after_pa"]
    scale = before.max()
    for pos, data, title in ((5, before, "3D, no control"), (6, after, "3D, control (own scale)")):
        ax = fig.add_subplot(2, 3, pos, projection="3d")
        r = data / max(data.max(), 1e-300)
        x, y, z = r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)
        ax.plot_surface(x, y, z, facecolors=colormaps["viridis"](np.clip(r, 0, 1)), linewidth=0, antialiased=False)
        ax.set_box_aspect((1, 1, 1))
        lim = max(1e-3, float(np.max(np.abs(np.concatenate([x.ravel(), y.ravel(), z.ravel()])))))
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_zlim(-lim, lim)
        ax.set_title(f"{title}: max {20 * np.log10(max(data.max(), 1e-300) / scale):.1f} dB", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _save(fig, path, 80)
    return path


def calibration_figures(cal, folder):
    """``lambda.png`` (estimation error against lambda at f0) and ``scattered.png`` (the paper's Figs 10
    and 11: magnitude and phase of the measured and estimated scattered field at every outer mic)."""
    from matplotlib.figure import Figure

    folder = Path(folder)
    i = cal.f0_index
    f0 = cal.frequencies[i]
    if cal.estimation_error is None:  # the primary was not measured: nothing to validate G with
        return
    fig = Figure(figsize=(7, 4.5))
    ax = fig.subplots()
    ax.loglog(cal.lambda_curve[:, 0], 100 * cal.lambda_curve[:, 1], "-o", ms=3, label="estimation error")
    ax.axvline(cal.lam_relative[i], color="C1", ls="--", label=f"chosen ({cal.lam_method})")
    ax.set_xlabel("lambda / largest singular value of T_in")
    ax.set_ylabel("||G p - s|| / ||s||  (%)")
    ax.set_title(f"{cal.rig['name']}: primary's scattered field at {f0:g} Hz; without regularisation "
                 f"{100 * cal.estimation_error_unregularized:.0f}%", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    _save(fig, folder / "lambda.png", 110)

    s, est = cal.scattered_primary()
    mics = np.arange(1, len(s) + 1)
    fig = Figure(figsize=(8, 6))
    a, b = fig.subplots(2, 1, sharex=True)
    a.plot(mics, 20 * np.log10(np.abs(s) + 1e-12), "o-", label="measured")
    a.plot(mics, 20 * np.log10(np.abs(est) + 1e-12), "s--", label="estimated, G p")
    a.set_ylabel("magnitude (dB FS)")
    a.set_title(f"{cal.rig['name']}: scattered field of the primary at {f0:g} Hz, estimation error "
                f"{100 * cal.estimation_error:.1f}%", fontsize=9)
    a.legend()
    a.grid(alpha=0.3)
    b.plot(mics, np.degrees(np.angle(s)), "o-")
    b.plot(mics, np.degrees(np.angle(est)), "s--")
    b.set_ylabel("phase (deg)")
    b.set_xlabel("outer mic")
    b.grid(alpha=0.3)
    fig.tight_layout()
    _save(fig, folder / "scattered.png", 110)


def run_figure(result, path):
    """End of a run, in the spirit of the paper's Figs 12 and 13: the estimated error over time, and the
    scattered level at every outer mic before and after control."""
    from matplotlib.figure import Figure

    t, e_pow = result.records.trace()  # every block's level (not frozen ones), merged in pairs in a long run
    if len(t) > PLOT_POINTS:  # a long run's: means of consecutive rows (a line of a million points is 100s of MB)
        n = len(t) // PLOT_POINTS + 1
        m = len(t) // n * n
        t, e_pow = t[:m].reshape(-1, n).mean(axis=1), e_pow[:m].reshape(-1, n).mean(axis=1)
    s = result.summary
    red = s["reduction_db"]
    fig = Figure(figsize=(9, 7))
    a, b = fig.subplots(2, 1)
    live = e_pow > 0  # the first blocks have no estimate yet
    a.plot(t[live], 10 * np.log10(e_pow[live]))
    a.set_xlabel("time (s)")
    a.set_ylabel("estimated error |e|^2 (dB FS)")
    tones = [t["frequency_hz"] for t in s.get("tones") or []] or [s["frequency_hz"]]
    where = (f"{s['band_hz'][0]:g}-{s['band_hz'][1]:g} Hz" if s.get("band_hz")
             else ", ".join(f"{f:g}" for f in tones) + " Hz")
    def db(key):  # a reduction, or what a null one is
        v = red.get(key)
        return "none" if v is None else f"{v:.1f} dB"

    truth = f"; truth {db('truth_mean')}" if "truth_mean" in red else ""
    if red and "measured_mean" not in red:  # an internal reference: nothing measured reads the scattered field
        a.set_title(f"{s['name']} at {where} (tracked): estimated {db('estimated_mean')}{truth}", fontsize=9)
    elif red:
        a.set_title(f"{s['name']} at {where}: measured {db('measured_mean')} mean, {db('measured_min')} min; "
                    f"optimum {db('optimum_mean')}{truth}", fontsize=9)
    else:
        a.set_title(f"{s['name']} at {where}: stopped before control ran long enough to evaluate", fontsize=9)
    a.grid(alpha=0.3)
    pm = result.per_mic
    unit = pm.get("level_unit", "dB FS") if pm else "dB FS"
    label = (f"scattered field in the band ({unit})" if s.get("band_hz") else
             f"scattered field at f0 ({unit})" if len(tones) == 1 else f"scattered field, all tones ({unit})")
    if pm and "scattered_before" in pm:
        mics = np.arange(1, len(pm["scattered_before"]) + 1)
        b.plot(mics, pm["scattered_before_level"], "o-", label="without control")
        b.plot(mics, pm["scattered_after_level"], "s-", label="with control")
        b.legend()
    elif pm and "truth_reduction_db" in pm:  # an internal reference: nothing measured, the simulator's truth
        mics = np.arange(1, len(pm["truth_reduction_db"]) + 1)
        b.plot(mics, pm["truth_reduction_db"], "o-", label="truth (simulator)")
        b.legend()
        label = "scattered field: dB quieter"
    b.set_xlabel("outer mic")
    b.set_ylabel(label)
    b.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    _save(fig, path, 110)
    return path


def bench_figure(res, path):
    """`anc-audio bench --blocks`: each case's core fraction against the block (frames per callback)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5, 4.2))
    ax = fig.add_subplot(1, 1, 1)
    blocks = res["blocks"]
    for name, fractions in res["by_block"].items():
        ax.plot(blocks, fractions, "o-", label=name)
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xticks(blocks, [str(b) for b in blocks])
    ax.axhline(1.0, color="0.5", lw=1, ls="--")
    ax.set_xlabel("block (frames per callback)")
    ax.set_ylabel("core fraction (one thread, adapting)")
    ax.set_title("the controller's whole per-block work against the block", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    path = Path(path)
    _save(fig, path, 100)
    return path


def rig_figure(rig, path):
    """A picture of a rig's arrangement (`check --figure`), as :func:`draw_rig` draws it: the PNG `path`."""
    path = Path(path)
    _save(draw_rig(rig)[0], path, 100)
    return path


def draw_rig(rig):
    """The body, the inner and outer mics, the loudspeakers, the primary (or where its plane wave comes from),
    the reference mic and the floor where the rig has them, in 3-D with equal axes and a legend of what each
    marker is and how many: (figure, axes)."""
    import mpl_toolkits.mplot3d  # noqa: F401 - registers the 3d projection
    from matplotlib.figure import Figure

    from .errors import RigError

    sc = rig.scene
    if sc is None:
        raise RigError(f"{rig.path}: scene: a picture needs the positions of a scene, and the rig has none")
    fig = Figure(figsize=(7.5, 6.5))
    ax = fig.add_subplot(projection="3d")
    body = sc.body
    extent = [np.reshape(body.center, (1, 3))]  # what the axes must hold: the body, the transducers
    if body.shape == "sphere":
        u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 25), np.linspace(0, np.pi, 13))
        pts = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], -1) * body.radius + body.center
        ax.plot_wireframe(pts[..., 0], pts[..., 1], pts[..., 2], color="0.55", linewidth=0.5)
        extent.append(pts.reshape(-1, 3))
    elif body.shape == "box":
        extent.append(_box_edges(ax, body, "0.4"))
    elif body.shape == "wall":  # its plane, as far as the transducers reach along it
        extent.append(_wall_patch(ax, body.wall, np.concatenate([sc.inner, sc.outer, sc.actuators])))
    elif body.shape != "none":  # a cylinder: its BEM mesh, coarse; a mesh: its own elements
        from .acoustics.bem import body_mesh

        v, e = body_mesh(body, np.inf if body.shape == "mesh" else body.radius_yz / 2)
        ax.plot_trisurf(v[:, 0], v[:, 1], v[:, 2], triangles=e, color="0.6", alpha=0.25, edgecolor="0.45",
                        linewidth=0.3)
        extent.append(v)
    ax.plot([], [], color="0.4", label=f"body: {body.shape}")  # the legend's entry, also for a sphere
    boxes = cabinets.of_scene(sc)
    for _, box in boxes:
        extent.append(_box_edges(ax, box, "tab:orange", 0.7))
    if boxes:
        ax.plot([], [], color="tab:orange", label=f"cabinets ({len(boxes)})")
    groups = [("inner mics", sc.inner, "o", "tab:blue"), ("outer mics", sc.outer, "^", "tab:green"),
              ("loudspeakers", sc.actuators, "s", "tab:red")]
    if sc.reference_mic is not None:
        groups.append(("reference mic", np.asarray(sc.reference_mic)[None], "x", "tab:purple"))
    if sc.primary.kind == "point":
        groups.append(("primary", np.asarray(sc.primary.position)[None], "*", "black"))
    shown = np.concatenate([np.reshape(p, (-1, 3)) for _, p, _, _ in groups] + extent)
    for label, p, marker, color in groups:
        p = np.reshape(p, (-1, 3))
        ax.scatter(p[:, 0], p[:, 1], p[:, 2], marker=marker, color=color, s=40 if marker == "*" else 14,
                   depthshade=False, label=f"{label} ({len(p)})")
    lo, hi = shown.min(axis=0), shown.max(axis=0)
    half = 0.55 * max(float(np.max(hi - lo)), 0.1)
    mid = 0.5 * (lo + hi)
    if sc.primary.kind == "plane_wave":  # an arrow from where the wave comes, towards the body
        d = np.asarray(sc.primary.direction)
        d = np.where(np.abs(d) < 1e-9, 0.0, d)  # cos(90 deg) is 6e-17
        start = np.asarray(body.center) + 0.9 * half * d
        ax.quiver(*start, *(-0.6 * half * d), color="black", arrow_length_ratio=0.25,
                  label=f"plane wave from ({d[0]:.2g}, {d[1]:.2g}, {d[2]:.2g})")
    if sc.floor is not None:
        mid[2] = max(mid[2], sc.floor.z + half)  # the floor at the bottom of the picture, or below it
        x, y = np.meshgrid([mid[0] - half, mid[0] + half], [mid[1] - half, mid[1] + half])
        ax.plot_surface(x, y, np.full_like(x, sc.floor.z), color="tab:brown", alpha=0.15)
        ax.plot([], [], color="tab:brown", alpha=0.5, linewidth=6, label=f"floor (z = {sc.floor.z:g} m)")
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_box_aspect((1, 1, 1))  # equal axes: a cube of the same metres each way
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"{rig.name}", fontsize=10)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return fig, ax


def _wall_patch(ax, wall, points, margin=0.3):
    """Draw the part of a wall's plane that faces `points` (its rectangle along two axes of the plane, `margin`
    beyond them); the patch's corners."""
    n = np.asarray(wall.normal)
    u = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    rel = np.asarray(points, float) - np.asarray(wall.point)
    a, b = rel @ u, rel @ v
    lo_a, hi_a, lo_b, hi_b = a.min() - margin, a.max() + margin, b.min() - margin, b.max() + margin
    corners = np.array([np.asarray(wall.point) + x * u + y * v for x, y in ((lo_a, lo_b), (hi_a, lo_b),
                                                                              (hi_a, hi_b), (lo_a, hi_b))])
    ax.plot_trisurf(corners[:, 0], corners[:, 1], corners[:, 2], triangles=[[0, 1, 2], [0, 2, 3]], color="0.6",
                    alpha=0.3, edgecolor="0.45", linewidth=0.3)
    return corners


def _box_edges(ax, box, color, linewidth=1.0):
    """Draw a box's (a Body's) twelve edges; its corners (8 x 3)."""
    corners = np.array([[x, y, z] for x in (-.5, .5) for y in (-.5, .5) for z in (-.5, .5)]) * box.size
    corners = corners @ box.rotation().T + box.center
    for i in range(8):
        for j in range(i + 1, 8):
            if bin(i ^ j).count("1") == 1:  # corners one edge apart
                ax.plot(*corners[[i, j]].T, color=color, linewidth=linewidth)
    return corners
