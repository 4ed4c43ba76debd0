"""A scene's transfer matrices T(f): receivers x sources, body present and removed.

Receivers are the inner mics, the outer mics, then the reference mic where the
scene has one (an acoustic reference); sources are the actuators
(monopoles driven by their volume acceleration, so each column is in Pa per
m^3/s^2) then the primary (normalised so that a unit drive gives the rig's
``level_pa`` at the body centre with the body removed).

Frequencies are computed in jobs (:func:`plan`: those that share a BEM mesh
assembled together) through a :class:`concurrent.futures.Executor` (a process
pool by default; a dask.distributed client's ``get_executor()`` works
unchanged) and cached on disk under a hash of everything they depend on.
"""

import dataclasses
import hashlib
import json
import multiprocessing
import os
import signal
import threading
import time
import zipfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import SceneError
from ..files import rounded
from ..geometry import Body
from . import cabinets, sphere
from . import wall
from .sources import Source, incident

# Bump when the physics or the numerics change: every cached scene becomes stale.
SCENE_VERSION = 3
# Top of the computed band relative to the rig's band: room for the FIR taper.
TAPER_RATIO = 1.25
# Most BEM elements that refining for transducers near the surface may ask for (dense matrices).
MAX_ELEMENTS = 4000
# Frequencies that share a BEM mesh are assembled together, at most this many per job and within this memory.
TOGETHER = 8
ASSEMBLY_BYTES = 1 << 30


@dataclass(frozen=True)
class SceneSpec:
    """Everything the transfer matrices depend on; picklable, so it travels to workers."""

    body: Body
    solver: str  # 'free', 'series' or 'bem'
    sources: tuple  # of Source
    receivers: tuple  # of (x, y, z), metres
    speed_of_sound: float
    elements_per_wavelength: float = 10.0
    mesh_cap_hz: float = np.inf  # above it, the mesh stays that of this frequency (the FIR taper region)
    floor: object = None  # a geometry.Floor: a rigid plane under the scene (the image method), or None
    cabinets: tuple = ()  # of Body: rigid boxes that stay when the body is removed (loudspeaker cabinets)
    mesh_receivers: tuple = ()  # the points that size the BEM's mesh, when not the receivers themselves

    def key(self, frequencies):
        """Hex digest identifying these matrices at `frequencies`."""
        d = dataclasses.asdict(self)
        for added in ("floor", "cabinets", "mesh_receivers"):  # a scene without them keeps the key it had before
            if not d[added]:
                del d[added]
        for points in ("receivers", "mesh_receivers"):
            if points in d:
                d[points] = np.round(np.asarray(getattr(self, points)), 9).tolist()
        for body, plain in zip((self.body, *self.cabinets), (d["body"], *d.get("cabinets", ()))):
            if body.mesh is None:  # a body without a mesh keeps its key
                del plain["mesh"]
            else:  # a mesh body by its content
                plain["mesh"] = body.mesh.digest
            if body.wall is None:
                del plain["wall"]
        d["frequencies"] = np.round(np.asarray(frequencies, float), 9).tolist()
        d["version"] = SCENE_VERSION
        if self.solver == "series" and any(self.body.center) and any(s.kind != "point" for s in self.sources):
            d["plane_wave_phase"] = 1  # the series missed a plane wave's phase at a sphere off the origin: stale
        # every float to 9 decimals: positions and angles derived through a libm's trigonometry differ in their last
        # bits from one CPU to another (paper-lab's cabinets and sources: another key on an AVX-512 core than on
        # the AVX2 one that shipped its scene), and a key must not
        return hashlib.sha256(json.dumps(rounded(d), sort_keys=True, default=float).encode()).hexdigest()



@dataclass
class Transfer:
    """Transfer matrices of a scene on a frequency grid.

    Attributes
    ----------
    frequencies : ndarray (F,)
        Hz.
    present, removed : ndarray (F, R, S) complex
        Pressure at each receiver per unit drive of each source, with the body
        present and removed (the loudspeakers' cabinets, where the scene has them, in both).
    elements : ndarray (F,) of int
        BEM elements used at each frequency (0 without BEM).
    seconds : float
        Wall time of the computation (0 when read from the cache).
    cache_path : str
    """

    frequencies: np.ndarray
    present: np.ndarray
    removed: np.ndarray
    elements: np.ndarray
    seconds: float = 0.0
    cache_path: str = ""
    from_cache: bool = False

    @property
    def scattered(self):
        """Scattered pressure, present minus removed: (F, R, S)."""
        return self.present - self.removed

    def at_receivers(self, rows):
        """The same matrices at some of the receivers (`rows`: a slice or indices)."""
        return Transfer(self.frequencies, self.present[:, rows], self.removed[:, rows], self.elements,
                        self.seconds, self.cache_path, self.from_cache)


def spec_from_rig(rig):
    """The :class:`SceneSpec` of a simulated rig."""
    sc = rig.scene
    if sc is None:
        raise SceneError(f"{rig.path}: scene: the rig has no scene to compute")
    c = sc.speed_of_sound
    sources = [Source("point", tuple(map(float, p)), sc.density) for p in sc.actuators]
    pr = sc.primary
    if pr.kind == "point":
        dist = np.linalg.norm(np.asarray(pr.position) - np.asarray(sc.body.center))
        sources.append(Source("point", pr.position, pr.level_pa * 4 * np.pi * dist))
    else:
        sources.append(Source("plane_wave", pr.direction, pr.level_pa))
    extra = [] if sc.reference_mic is None else [sc.reference_mic]
    receivers = tuple(tuple(map(float, p)) for p in np.concatenate([sc.inner, sc.outer, np.reshape(extra, (-1, 3))]))
    boxes = tuple(box for _, box in cabinets.of_scene(sc))
    return SceneSpec(body=sc.body, solver=_solver(sc.body, sc.solver, sc.floor, boxes), sources=tuple(sources),
                     receivers=receivers, speed_of_sound=c, elements_per_wavelength=sc.elements_per_wavelength,
                     mesh_cap_hz=float(sc.band_hz[1]), floor=sc.floor, cabinets=boxes)


def _solver(body, choice, floor=None, boxes=()):
    if body.shape == "wall":  # exact by its image (the rig refuses a floor, cabinets or another solver with it)
        return "wall"
    if boxes:
        if choice == "series":
            raise SceneError("loudspeaker cabinets have no series solution: use the BEM (scene.solver: bem or auto)")
        return "bem"
    if body.shape == "none":
        return "free"
    if choice == "series" and body.shape != "sphere":
        raise SceneError("the series solver is for a sphere only; use bem for a box")
    if choice == "series" and floor is not None:
        raise SceneError("a sphere above a floor has no series solution: use the BEM (scene.solver: bem or auto)")
    if choice == "auto":
        return "series" if body.shape == "sphere" and floor is None else "bem"
    return choice


def frequency_grid(band_hz, step_hz):
    """Frequencies step, 2 step, ... up to TAPER_RATIO times the top of the band (Hz)."""
    top = TAPER_RATIO * band_hz[1]
    return step_hz * np.arange(1, int(np.ceil(top / step_hz - 1e-9)) + 1)


def mesh_size(spec, frequency_hz, points):
    """Element edge in metres at a frequency.

    `elements_per_wavelength` per wavelength (at `mesh_cap_hz` above it: the
    taper region of a scene needs no accuracy), and no larger than the distance
    of the nearest source or receiver from the surface (a coarse surface
    solution is wrong near the body, whatever the wavelength), unless that
    would take more than MAX_ELEMENTS elements.
    """
    h = spec.speed_of_sound / min(frequency_hz, spec.mesh_cap_hz) / spec.elements_per_wavelength
    positions = [s.position for s in spec.sources if s.kind == "point"]
    near = float(np.min(spec.body.distance(np.concatenate([np.atleast_2d(points), np.reshape(positions, (-1, 3))]))))
    area = spec.body.area()
    h_bound = np.sqrt(2 * area / MAX_ELEMENTS)  # two triangles per h x h square
    return max(min(h, near), min(h, h_bound))


def cabinet_mesh_size(spec, frequency_hz, points):
    """Element edge of the cabinets in metres at a frequency: as :func:`mesh_size`, the distance that bounds it
    that of `points` alone (each driver is just in front of its own cabinet's face: its field there is
    integrated finely instead, :meth:`.bem.BemSolver._rhs`)."""
    h = spec.speed_of_sound / min(frequency_hz, spec.mesh_cap_hz) / spec.elements_per_wavelength
    near = min(float(np.min(box.distance(np.atleast_2d(points)))) for box in spec.cabinets)
    h_bound = np.sqrt(2 * sum(box.area() for box in spec.cabinets) / MAX_ELEMENTS)
    return max(min(h, near), min(h, h_bound))


def bem_mesh(spec, frequency_hz, near_points):
    """The BEM's mesh of a scene's body and cabinets at a frequency (with their images over a floor), the Gauss
    order of the field's quadrature for `near_points`, and which elements are the cabinets' (None without):
    (vertices, elements, potential_order, fixed)."""
    from . import bem

    parts, sizes = [], []  # ((vertices, elements), stays when the body is removed)
    if spec.body.shape != "none":
        sizes.append(mesh_size(spec, frequency_hz, near_points))
        parts.append((bem.body_mesh(spec.body, sizes[-1]), False))
    if spec.cabinets:
        sizes.append(cabinet_mesh_size(spec, frequency_hz, near_points))
        parts += [(bem.body_mesh(box, sizes[-1]), True) for box in spec.cabinets]
    offsets = np.cumsum([0] + [len(v) for (v, _), _ in parts])
    verts = np.concatenate([v for (v, _), _ in parts])
    elems = np.concatenate([e + o for ((_, e), _), o in zip(parts, offsets)])
    fixed = np.concatenate([np.full(len(e), stays) for (_, e), stays in parts])
    if spec.floor is not None:
        verts, elems, fixed = bem.with_image(verts, elems, spec.floor, fixed=fixed)
    near = min(float(np.min(b.distance(near_points))) for b in (spec.body, *spec.cabinets))
    return verts, elems, int(np.clip(np.ceil(4 * max(sizes) / near), 4, 20)), fixed if spec.cabinets else None


class Scatterer:
    """The rigid body of a scene at one frequency: scattered fields of any sources at any points, and the
    field with the body removed (the free field, with the cabinets' scattering where the scene has them).

    Built by :func:`scatterers` (or alone: its own BEM solver); the BEM's surface solutions are computed
    once per set of sources and reused for every set of points.
    """

    def __init__(self, spec, frequency_hz, near_points, solver=None):
        self.spec = spec
        self.k = 2 * np.pi * frequency_hz / spec.speed_of_sound
        self.elements = 0
        self._bem = None
        self._solutions = {}
        if spec.solver == "bem":
            if solver is None:
                from . import bem

                verts, elems, order, fixed = bem_mesh(spec, frequency_hz, near_points)
                solver = bem.BemSolver(verts, elems, self.k, potential_order=order, floor=spec.floor, fixed=fixed)
            self._bem = solver
            self.elements = solver.elements

    def fields(self, points, sources, weights=None):
        """The body's scattered pressure (present minus removed) and the pressure with the body removed at
        `points` (P x 3): two P x S, or P x N for source `weights` (S x N); one potential evaluation for both."""
        pts = np.atleast_2d(np.asarray(points, float))
        sources = tuple(sources)
        removed = incident(pts, sources, self.k, self.spec.floor)
        if weights is not None:
            removed = removed @ weights
        if self.spec.solver == "free":
            return np.zeros_like(removed), removed
        if self.spec.solver == "wall":
            out = wall.reflected(pts, sources, self.k, self.spec.body.wall, self.spec.speed_of_sound)
            return (out if weights is None else out @ weights), removed
        if self.spec.solver == "series":
            body = self.spec.body
            out = sphere.scattered(pts, sources, self.k, body.radius, body.center)
            return (out if weights is None else out @ weights), removed
        if sources not in self._solutions:
            present, fixed = self._bem.surface_pressures(sources)  # one right-hand side for both stages
            self._solutions[sources] = present if self._bem.kept is None else np.concatenate([present - fixed,
                                                                                             fixed], 1)
        coeffs = self._solutions[sources]
        if weights is not None:  # the surface solutions are in bempp's convention: combine with conjugate weights
            w = np.conj(weights)
            coeffs = coeffs @ w if self._bem.kept is None else np.concatenate(
                [coeffs[:, :len(sources)] @ w, coeffs[:, len(sources):] @ w], 1)
        out = self._bem.field(pts, coeffs)
        if self._bem.kept is None:
            return out, removed
        n = out.shape[1] // 2
        return out[:, :n], removed + out[:, n:]

    def scattered(self, points, sources, weights=None):
        """Scattered pressure of the body at `points` (P x 3): P x S, or P x N for source `weights` (S x N)."""
        return self.fields(points, sources, weights)[0]

    def removed(self, points, sources, weights=None):
        """Pressure with the body removed at `points` (P x 3): P x S, or P x N for source `weights` (S x N)."""
        return self.fields(points, sources, weights)[1]


def mesh_groups(spec, frequencies, near_points):
    """The frequencies' indices grouped by the BEM mesh (and field quadrature) they share, in order:
    a list of (indices, (vertices, elements, potential_order)). Without a BEM, one group."""
    freqs = np.atleast_1d(np.asarray(frequencies, float))
    if spec.solver != "bem":
        return [(np.arange(len(freqs)), None)]
    groups = {}
    for i, f in enumerate(freqs):
        mesh = bem_mesh(spec, f, near_points)
        key = (mesh[0].round(12).tobytes(), mesh[1].tobytes(), mesh[2])  # (`fixed` follows from the mesh)
        groups.setdefault(key, ([], mesh))[0].append(i)
    return [(np.array(ix), mesh) for ix, mesh in groups.values()]


def chunks(indices, dofs):
    """`indices` of frequencies sharing a mesh of `dofs` unknowns in pieces that are assembled together: at most
    TOGETHER each and ASSEMBLY_BYTES of matrices (complex, dofs x dofs each), as even as that allows."""
    size = int(max(1, min(TOGETHER, ASSEMBLY_BYTES // (16 * dofs**2))))
    return [part for part in np.array_split(np.asarray(indices), int(np.ceil(len(indices) / size))) if len(part)]


def scatterers(spec, frequencies, near_points):
    """(index, :class:`Scatterer`) at each of `frequencies`, a piece of the frequencies that share a BEM mesh
    at a time (their matrices assembled together: :meth:`.bem.BemSolver.at_wavenumbers`, in :func:`chunks`),
    so that only one piece's solvers are held at once."""
    freqs = np.atleast_1d(np.asarray(frequencies, float))
    for ix, mesh in mesh_groups(spec, freqs, near_points):
        if mesh is None:
            for i in ix:
                yield int(i), Scatterer(spec, freqs[i], near_points)
            continue
        from . import bem

        verts, elems, order, fixed = mesh
        for part in chunks(ix, len(verts)):
            ks = 2 * np.pi * freqs[part] / spec.speed_of_sound
            solvers = bem.BemSolver.at_wavenumbers(verts, elems, ks, potential_order=order, floor=spec.floor,
                                                   fixed=fixed)
            for i, solver in zip(part, solvers):
                yield int(i), Scatterer(spec, freqs[i], near_points, solver)


def mesh_points(spec):
    """The points that size a scene's BEM mesh (near them it is finer): its `mesh_receivers`, else its
    receivers."""
    return np.asarray(spec.mesh_receivers or spec.receivers, float)


def transfers_at(spec, frequencies, points=None):
    """Transfer matrices at several frequencies: a list of (present, removed, elements) as :func:`transfer_at`
    gives them, the frequencies that share a BEM mesh solved together."""
    pts = np.asarray(spec.receivers if points is None else points, float)
    out = [None] * len(np.atleast_1d(frequencies))
    for i, body in scatterers(spec, frequencies, mesh_points(spec) if points is None else pts):
        scattered, removed = body.fields(pts, spec.sources)
        out[i] = (removed + scattered, removed, body.elements)
    return out


def transfer_at(spec, frequency_hz, points=None):
    """Transfer matrices at one frequency.

    Parameters
    ----------
    spec : SceneSpec
    frequency_hz : float
    points : array_like (P, 3), optional
        Receivers to use instead of the spec's.

    Returns
    -------
    present, removed : ndarray (R, S) complex
    elements : int
    """
    return transfers_at(spec, [frequency_hz], points)[0]


def single_thread_worker():
    """Process-pool initializer: one numba thread per worker, so that the workers share the cores; Ctrl+C
    ignored, as the command's to take (it stops its pool: :func:`stop_pool`): the SIGINT a terminal sends its
    whole process group had been a worker's job's error, or a traceback where it came inside numba's compiler.

    numba guards the start of its threads with a lock between processes where processes are forked (a
    fork server's are), a named semaphore; a worker forks nothing, so its lock is its own threads' (a
    worker that :func:`stop_pool` terminates would leave the named one to the resource tracker, which
    warned of "leaked semaphore objects" after every Ctrl+C)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        import numba
        from numba.np.ufunc import parallel

        if getattr(parallel, "_backend_init_process_lock", False) is None:  # (numba's own name for it)
            parallel._backend_init_process_lock = threading.RLock()
        numba.set_num_threads(1)
    except Exception:  # pragma: no cover - numba missing or already configured
        pass


class Pool(ProcessPoolExecutor):
    """A process pool whose with-block, left by an exception (Ctrl+C, SIGTERM, a job's error), stops it at once
    (:func:`stop_pool`): an executor's own exit waits for every job already handed to a worker."""

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            return super().__exit__(exc_type, exc, tb)
        stop_pool(self)
        return False


def process_pool(workers=None):
    """A :class:`Pool` of `workers` (default: one per core) single-threaded workers, started by a fork server:
    a worker forked from a process that has run the BEM (GNU OpenMP's threads) dies at once ("fork() called
    from a process already using GNU OpenMP"), which a study followed by a scene in one process did."""
    return Pool(max_workers=workers or os.cpu_count() or 1, initializer=single_thread_worker,
                mp_context=multiprocessing.get_context("forkserver"))


def stop_pool(executor):
    """Stop a process pool at once: its queued jobs cancelled, its workers terminated in the jobs they run
    (``shutdown`` alone waits for every job already handed to a worker).

    The shutdown comes first: the pool's own thread drops the cancelled jobs before it finds its workers gone
    (the other way round, Python 3.11's sets its BrokenProcessPool on a job ``map`` had cancelled, and dies).
    The workers' ends are watched through their sentinels, never by polling them: that thread polls them too
    (``is_alive``), and of two threads waiting on one child one is told there is no such child, which a
    process object reads as still running (a CI run saw a reaped worker reported alive). That thread reaps
    them, and is joined (``shutdown(wait=False)`` forgets it); then each is joined, at once where reaped."""
    from multiprocessing.connection import wait

    workers = list((getattr(executor, "_processes", None) or {}).values())  # (Python 3.14: terminate_workers)
    manager = getattr(executor, "_executor_manager_thread", None)
    executor.shutdown(wait=False, cancel_futures=True)
    for w in workers:
        w.terminate()
    running = {w.sentinel: w for w in workers}
    deadline = time.monotonic() + 2.0
    while running and deadline > time.monotonic():
        for sentinel in wait(list(running), deadline - time.monotonic()):
            del running[sentinel]
    for w in running.values():  # SIGTERM caught (a handler that asks the job to finish): not waited for
        w.kill()
    if manager is not None:
        manager.join(10.0)
    for w in workers:  # (a thread that died or hangs has not reaped them all)
        w.join(5.0)


def _transfers_job(args):
    spec, freqs = args
    return transfers_at(spec, freqs)


def plan(spec, frequencies):
    """The jobs of a scene's computation: lists of frequency indices that share a BEM mesh, at most
    TOGETHER and within ASSEMBLY_BYTES of matrices each, the costliest first (dofs squared times
    frequencies: the pool stays busy to the end)."""
    freqs = np.atleast_1d(np.asarray(frequencies, float))
    if spec.solver != "bem":
        return [[int(i)] for i in np.argsort(-freqs)]
    jobs = []
    for ix, (verts, *_) in mesh_groups(spec, freqs, mesh_points(spec)):
        jobs += [(len(verts)**2 * len(part), list(part)) for part in chunks(ix, len(verts))]
    jobs.sort(key=lambda job: -job[0])
    return [[int(i) for i in part] for _, part in jobs]


def compute(spec, frequencies, executor=None, progress=None):
    """Transfer matrices over a frequency grid, each job of :func:`plan` a task of `executor`.

    Parameters
    ----------
    spec : SceneSpec
    frequencies : array_like (F,)
    executor : concurrent.futures.Executor, optional
        Default: a process pool with one single-threaded worker per core.
    progress : callable, optional
        Called as ``progress(done, total)`` after each job (in frequencies).
    """
    freqs = np.asarray(frequencies, float)
    t0 = time.perf_counter()
    jobs = plan(spec, freqs)
    own = executor is None and spec.solver == "bem" and len(jobs) > 1
    if own:
        executor = process_pool()
    try:
        tasks = [(spec, tuple(float(freqs[i]) for i in job)) for job in jobs]
        results = executor.map(_transfers_job, tasks) if executor is not None else map(_transfers_job, tasks)
        out = [None] * len(freqs)
        done = 0
        for job, res in zip(jobs, results):
            for i, r in zip(job, res):
                out[i] = r
            done += len(job)
            if progress:
                progress(done, len(freqs))
    except BaseException:  # Ctrl+C, SIGTERM, a job's error: the queued jobs' minutes are not waited for
        if own:
            stop_pool(executor)
            executor = None  # collected now: its queues' semaphores released before the exit, not warned of
        raise
    if own:
        executor.shutdown()
    present = np.stack([o[0] for o in out])
    removed = np.stack([o[1] for o in out])
    elements = np.array([o[2] for o in out])
    return Transfer(freqs, present, removed, elements, seconds=time.perf_counter() - t0)


def cache_path(spec, frequencies, cache_dir, name="scene"):
    """Where the transfer matrices of `spec` at `frequencies` are cached."""
    return Path(cache_dir) / f"{name}-{spec.key(frequencies)[:16]}.npz"


def cached(spec, frequencies, cache_dir, name="scene"):
    """The cached transfer matrices, or None when there are none (or the file is unreadable or foreign).

    The file's name starts with the rig's name, but its key is the scene's:
    a rig of another name with the same scene (a copy with other control
    settings, in any folder) finds it too, in `cache_dir` or among the
    shipped scenes (:func:`anc_audio.bundled.shipped_cache`).
    """
    from ..bundled import shipped_cache

    key = spec.key(frequencies)
    path = cache_path(spec, frequencies, cache_dir, name)
    candidates = [path] + sorted(Path(cache_dir).glob(f"*-{key[:16]}.npz"))
    candidates += sorted(shipped_cache().glob(f"*-{key[:16]}.npz"))
    for p in candidates:
        try:
            with np.load(p) as z:
                if str(z["key"]) == key:
                    return Transfer(z["frequencies"], z["present"], z["removed"], z["elements"],
                                    cache_path=str(p), from_cache=True)
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
            continue
    return None


def load_or_compute(spec, frequencies, cache_dir, name="scene", executor=None, progress=None, along=()):
    """Transfer matrices from the cache when they are there, else computed and cached (atomically).

    `along`: scenes that differ from `spec` in their receivers alone (each a SceneSpec whose mesh is sized by
    `spec`'s receivers: ``mesh_receivers``), computed in the same BEM solves when `spec` has to be and not
    already cached, each cached under its own key (a drifting lab's knocked mics: :mod:`..backends.lab_drift`).
    """
    tr = cached(spec, frequencies, cache_dir, name)
    if tr is not None:
        return tr
    others = [s for s in along if cached(s, frequencies, cache_dir, name) is None]
    for s in others:
        if dataclasses.replace(s, receivers=spec.receivers, mesh_receivers=spec.mesh_receivers) != spec or \
                not np.array_equal(mesh_points(s), mesh_points(spec)):
            raise ValueError("load_or_compute: a scene computed along differs in more than its receivers")
    parts = [spec, *others]
    merged = dataclasses.replace(spec, receivers=tuple(p for s in parts for p in s.receivers),
                                 mesh_receivers=tuple(map(tuple, mesh_points(spec))))
    whole = compute(merged, frequencies, executor, progress)
    start = 0
    for s in parts:
        part = whole.at_receivers(slice(start, start + len(s.receivers)))
        start += len(s.receivers)
        _write(s, frequencies, part, cache_path(s, frequencies, cache_dir, name))
        if s is spec:
            tr = part
    return tr


def _write(spec, frequencies, tr, path):
    """Cache `tr`, the transfer matrices of `spec`, at `path` (atomically); sets its cache_path."""
    tr.cache_path = str(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}.npz")
        np.savez_compressed(tmp, key=spec.key(frequencies), frequencies=tr.frequencies, present=tr.present,
                            removed=tr.removed, elements=tr.elements)
        os.replace(tmp, path)
    except OSError as exc:
        raise SceneError(f"{path}: cannot write the scene cache: {exc.strerror}") from None


def default_cache_dir(rig):
    """``cache/`` beside the rig file, where it can be written; else the user's cache (a bundled rig of an
    installation that cannot be written: :func:`anc_audio.bundled.user_cache`)."""
    from ..bundled import user_cache, writable

    here = Path(rig.path).resolve().parent / "cache" if rig.path else Path.cwd() / "cache"
    return here if writable(here) else user_cache()
