"""The BEM (bempp-cl, Burton-Miller) against the exact sphere series, and the box's physics.

Slow: bempp-cl compiles its kernels once per process (about a minute), then each
frequency takes seconds.
"""

import numpy as np
import pytest

from anc_audio.acoustics import bem, sphere
from anc_audio.acoustics.sources import Source

pytestmark = pytest.mark.slow
pytest.importorskip("bempp_cl")

BOX = (1.56, 0.94, 0.5)
C = 343.42


def _unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_meshes_are_closed_and_outward():
    for verts, elems in (bem.box_mesh(BOX, 0.2), bem.sphere_mesh(1.0, 0.1)):
        a, b, c = (verts[elems[:, i]] for i in range(3))
        normal = np.cross(b - a, c - a)
        # outward: the divergence theorem gives the enclosed volume
        volume = np.sum(np.einsum("ij,ij->i", (a + b + c) / 3, normal)) / 6
        assert volume > 0
        edges = np.sort(np.concatenate([elems[:, [0, 1]], elems[:, [1, 2]], elems[:, [2, 0]]]), axis=1)
        _, counts = np.unique(edges, axis=0, return_counts=True)
        assert np.all(counts == 2)  # closed: every edge shared by two triangles
    verts, elems = bem.box_mesh(BOX, 0.2)
    a, b, c = (verts[elems[:, i]] for i in range(3))
    assert np.sum(np.linalg.norm(np.cross(b - a, c - a), axis=1)) / 2 == pytest.approx(
        2 * (BOX[0] * BOX[1] + BOX[1] * BOX[2] + BOX[0] * BOX[2]))
    assert len(bem.sphere_mesh(1.0, 0.1)[1]) <= 2100


@pytest.mark.parametrize("ka", [1.0, 3.0])
def test_bem_sphere_matches_the_series_within_two_percent(ka):
    rng = np.random.default_rng(3)
    a = 1.0
    verts, elems = bem.sphere_mesh(a, 0.1)
    assert len(elems) <= 2100
    k = ka / a
    sources = [Source("plane_wave", (1.0, 0.0, 0.0), 1.0), Source("plane_wave", tuple(_unit(rng, 1)[0]), 1.0),
               Source("point", tuple(2.5 * _unit(rng, 1)[0]), 1.0)]
    pts = _unit(rng, 12) * rng.uniform(1.1, 3.0, (12, 1)) * a
    got = bem.BemSolver(verts, elems, k).scattered(pts, sources)
    ref = sphere.scattered(pts, sources, k, a)
    for s in range(len(sources)):
        assert np.max(np.abs(got[:, s] - ref[:, s])) <= 0.02 * np.max(np.abs(ref[:, s])), s
    # plane waves scatter strongly everywhere: point by point too
    assert np.all(np.abs(got[:, :2] - ref[:, :2]) <= 0.02 * np.abs(ref[:, :2]))


def test_bem_box_is_reciprocal_within_one_percent():
    f = 280.0
    k = 2 * np.pi * f / C
    verts, elems = bem.box_mesh(BOX, C / f / 14)  # about 1.3% at 10 elements per wavelength, 0.5% at 14
    pts = np.array([[1.3, 0.2, 0.1], [0.0, 1.2, -0.2], [-1.5, -0.4, 0.3], [0.4, -0.3, 0.9]])
    srcs = [Source("point", tuple(p), 1.0) for p in pts]
    s = bem.BemSolver(verts, elems, k).scattered(pts, srcs)
    off = ~np.eye(len(pts), dtype=bool)
    assert np.max(np.abs(s - s.T)[off] / np.abs(s)[off]) < 0.01


def test_no_spurious_peak_at_the_box_interior_resonance():
    # first interior Dirichlet mode of the box, (1, 1, 1): c/2 sqrt(sum 1/L^2), about 404 Hz
    f_res = C / 2 * np.sqrt(sum(1 / x**2 for x in BOX))
    assert f_res == pytest.approx(404.2, abs=0.2)
    verts, elems = bem.box_mesh(BOX, C / 420.0 / 7)
    src = [Source("point", (2.0, 0.3, 0.1), 1.0)]
    pts = np.array([[0.0, 1.5, 0.2], [-2.0, 0.0, 0.0], [1.2, -0.8, 0.3]])
    freqs = f_res + np.array([-6.0, -3.0, 0.0, 3.0, 6.0])

    def response(coupling, fs=freqs):
        return np.array([bem.BemSolver(verts, elems, 2 * np.pi * f / C, coupling=coupling).scattered(pts, src)[:, 0]
                         for f in fs])

    def roughness(r):
        # departure of each inner frequency from the straight line through its neighbours
        return np.abs(r[1:-1] - 0.5 * (r[:-2] + r[2:])) / np.abs(r[1:-1])

    bm = roughness(response(1.0))
    # as smooth at the resonance as beside it (the rest is the phase turning with the delay)
    assert bm.max() < 0.05
    assert np.all(bm[1] < 1.3 * np.maximum(bm[0], bm[2]))
    # the plain direct formulation does go wrong there: this test can see a spurious peak (the resonance and
    # its two neighbours are enough for that, two solves fewer)
    cbie = roughness(response(0.0, freqs[1:4]))
    assert cbie[0].max() > 3 * bm[1].max()


def _threaded_sum(n):
    """A numba-parallel sum (numba's threading layer: GNU OpenMP where the BEM runs on it), in a pool's worker."""
    import numba

    @numba.njit(parallel=True)
    def total(m):
        acc = 0.0
        for i in numba.prange(m):
            acc += i
        return acc

    return total(n), numba.threading_layer()


def test_a_scene_computes_in_its_process_pool_after_a_bem_solve_in_this_process(monkeypatch):
    """numba's threads (GNU OpenMP's, which bempp-cl's parallel kernels start) running in this process: a pool
    that forked workers from it lost them at once ("fork() called from a process already using GNU OpenMP", a
    study then a calibration's scene in one script): the pool's workers come from a fork server. The workers
    here run numba's threads (a BEM in each would build bempp-cl's grids again: 17 s of CI per worker), and a
    BEM scene of several frequencies takes that pool by default."""
    from concurrent.futures import ThreadPoolExecutor

    import numba

    from anc_audio.acoustics import scene
    from anc_audio.geometry import Body

    box = scene.SceneSpec(Body("box", (0.4, 0.3, 0.2)), "bem", (Source("point", (1.0, 0.2, 0.1), 1.204),),
                          ((0.6, 0.0, 0.0), (0.0, 0.5, 0.1)), 343.0)
    here = scene.transfer_at(box, 600.0)[0]  # the BEM in this process
    assert _threaded_sum(10)[0] == 45.0  # and numba's threads started in it
    with scene.process_pool(2) as pool:
        done = list(pool.map(_threaded_sum, [1000, 2000]))
    assert [d[0] for d in done] == [499500.0, 1999000.0] and {d[1] for d in done} == {numba.threading_layer()}
    pools = []
    monkeypatch.setattr(scene, "process_pool", lambda: pools.append(ThreadPoolExecutor(1)) or pools[-1])
    # two meshes (two jobs: frequencies sharing a mesh would be one)
    assert np.allclose(scene.compute(box, np.array([120.0, 600.0])).present[1], here) and len(pools) == 1
