"""Scattering by any rigid body: bempp-cl, Burton-Miller formulation.

The total surface pressure u of a sound-hard body solves (bempp-cl's signs,
exp(-i w t) convention, exterior normal)

    (1/2 I - K + eta W) u = u_inc + eta du_inc/dn,   eta = i / k,

the Burton-Miller combination of the direct boundary integral equation and its
normal derivative, which has a unique solution at every frequency: no
spurious peaks at the interior resonances of the body (for the paper's box the
first is near 404 Hz). The scattered pressure outside is the double-layer
potential of u. Incident fields come from :mod:`.sources` in the DSP
convention; they are conjugated on the way in, and the result on the way out.

bempp-cl is imported when a solver is built, so that everything else works
without it.
"""

import contextlib
import functools
import io
from collections import namedtuple

import numpy as np
from scipy.linalg import lu_factor, lu_solve

from ..errors import SceneError
from ..geometry import ROUND_CYLINDER
from ..surface_mesh import subdivided
from .sources import incident, incident_gradient

# Symmetric 6-point Gauss rule on the reference triangle (degree 4), weights summing to 1.
_A, _B = 0.445948490915965, 0.091576213509771
_WA, _WB = 0.223381589678011, 0.109951743655322
_QUAD_XI = np.array([[_A, _A], [1 - 2 * _A, _A], [_A, 1 - 2 * _A], [_B, _B], [1 - 2 * _B, _B], [_B, 1 - 2 * _B]])
_QUAD_W = np.array([_WA, _WA, _WA, _WB, _WB, _WB])

# Deepest cut of an element near a point source for the right-hand side: 4^5 triangles of the 6-point rule.
MAX_SUBDIVISION = 5


@functools.lru_cache(maxsize=None)
def _subdivided_rule(level):
    """The 6-point rule on each of the 4^level triangles of the reference triangle cut at its mid-edges:
    (points Q x 2, weights Q summing to 1)."""
    tris = [np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])]
    for _ in range(level):
        tris = [piece for a, b, c in tris for piece in (
            np.array([a, (a + b) / 2, (a + c) / 2]), np.array([(a + b) / 2, b, (b + c) / 2]),
            np.array([(a + c) / 2, (b + c) / 2, c]), np.array([(a + b) / 2, (b + c) / 2, (a + c) / 2]))]
    xi = np.concatenate([a + _QUAD_XI[:, :1] * (b - a) + _QUAD_XI[:, 1:] * (c - a) for a, b, c in tris])
    return xi, np.tile(_QUAD_W / len(tris), len(tris))


def _bempp():
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # it prints a note when gmsh is absent
            import bempp_cl.api as bempp
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise SceneError(f"a scene of this body needs the BEM, which is the extra 'bem': pip install "
                         f"'anc-audio[bem]' (bempp-cl; {exc})") from None
    return bempp


def box_mesh(size, h, center=(0.0, 0.0, 0.0), rotation=None):
    """Structured triangle mesh of a box surface, outward oriented.

    Parameters
    ----------
    size : sequence of 3 float
        Edge lengths in metres.
    h : float
        Largest element edge (along the box edges) in metres; each edge gets
        at least two divisions.
    center : sequence of 3 float
    rotation : ndarray (3, 3), optional
        Body-to-scene rotation.

    Returns
    -------
    vertices : ndarray (V, 3)
    elements : ndarray (E, 3) of int
    """
    size = np.asarray(size, float)
    n = np.maximum(2, np.ceil(size / h - 1e-9).astype(int))
    ticks = [np.linspace(-s / 2, s / 2, m + 1) for s, m in zip(size, n)]
    verts, tris = [], []
    for axis in range(3):
        a, b = [i for i in range(3) if i != axis]
        for side in (-1.0, 1.0):
            ua, ub = np.meshgrid(ticks[a], ticks[b], indexing="ij")
            p = np.zeros(ua.shape + (3,))
            p[..., a], p[..., b], p[..., axis] = ua, ub, side * size[axis] / 2
            base = sum(len(v) for v in verts)
            idx = base + np.arange(ua.size).reshape(ua.shape)
            v00, v10, v01, v11 = idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]
            t = np.concatenate([np.stack([v00, v10, v11], -1).reshape(-1, 3),
                                np.stack([v00, v11, v01], -1).reshape(-1, 3)])
            # e_a x e_b is +e_axis when (a, b, axis) is cyclic; outward is side * e_axis
            outward_sign = (1.0 if (a, b, axis) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0) * side
            if outward_sign < 0:
                t = t[:, ::-1]
            verts.append(p.reshape(-1, 3))
            tris.append(t)
    vertices = np.concatenate(verts)
    elements = np.concatenate(tris)
    # merge the vertices shared by neighbouring faces
    key = np.round(vertices / (1e-6 * size.max()))
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    vertices, elements = vertices[first], inverse.ravel()[elements]
    if rotation is not None:
        vertices = vertices @ np.asarray(rotation).T
    return vertices + np.asarray(center, float), elements


def cylinder_mesh(radius, length, h, round_caps=False, center=(0.0, 0.0, 0.0), rotation=None):
    """Triangle mesh of a cylinder along the body frame's x (`length` end to end), flat or round capped,
    outward oriented: rings of vertices along the side, each cap a disc (or a hemisphere) of rings whose
    points thin towards its centre, triangulated in its own plane (Delaunay of the disc, or of the
    hemisphere's azimuthal projection).

    Returns
    -------
    vertices : ndarray (V, 3)
    elements : ndarray (E, 3) of int
    """
    from scipy.spatial import Delaunay

    n_round = max(8, int(np.ceil(2 * np.pi * radius / h)))
    straight = length - 2 * radius if round_caps else length
    n_side = 0 if straight < 1e-9 else max(1, int(np.ceil(straight / h - 1e-9)))  # 0: a sphere, two caps
    theta = 2 * np.pi * np.arange(n_round) / n_round
    xs = np.linspace(-straight / 2, straight / 2, n_side + 1)
    side = np.stack([np.repeat(xs, n_round), radius * np.tile(np.cos(theta), n_side + 1),
                     radius * np.tile(np.sin(theta), n_side + 1)], axis=1)
    ring = np.arange(n_round)
    tris = []
    for i in range(n_side):
        a, b = i * n_round + ring, i * n_round + (ring + 1) % n_round
        c, d = a + n_round, b + n_round
        tris += [np.stack([a, b, d], 1), np.stack([a, d, c], 1)]
    verts = [side]
    n_levels = max(1, int(np.ceil((np.pi / 2 if round_caps else 1.0) * radius / h)))
    s_k = np.linspace(1.0, 0.0, n_levels + 1)  # each ring's radius in the cap's plane (the rim 1, the centre 0)
    phi = (1.0 - s_k) * np.pi / 2  # a round cap's latitude: the plane is its azimuthal projection
    radial, axial = (np.cos(phi), np.sin(phi)) if round_caps else (s_k, np.zeros_like(s_k))
    plane, where = [np.column_stack([np.cos(theta), np.sin(theta)])], [np.column_stack([np.cos(theta), np.sin(theta)])]
    height = [np.zeros(n_round)]
    for k in range(1, n_levels + 1):
        n_k = 1 if k == n_levels else max(6, int(round(n_round * radial[k])))
        t_k = 2 * np.pi * (np.arange(n_k) + 0.5 * (k % 2)) / n_k
        circle = np.column_stack([np.cos(t_k), np.sin(t_k)])
        plane.append(s_k[k] * circle)
        where.append(radial[k] * circle)
        height.append(np.full(n_k, axial[k]))
    cap_tris = Delaunay(np.concatenate(plane)).simplices  # the same for both caps
    where, height = np.concatenate(where), np.concatenate(height)
    for sign in (-1.0, 1.0):  # each cap, its rim the side's end ring
        pts = np.column_stack([sign * (straight / 2 + radius * height), radius * where])
        rim = np.arange(n_round) + (0 if sign < 0 else n_side * n_round)
        index = np.concatenate([rim, sum(len(v) for v in verts) + np.arange(len(pts) - n_round)])
        verts.append(pts[n_round:])
        tris.append(index[cap_tris])
    vertices, elements = np.concatenate(verts), np.concatenate(tris)
    # outward: the body is convex, so a face's normal points away from the centre
    v0, v1, v2 = (vertices[elements[:, i]] for i in range(3))
    centroid = (v0 + v1 + v2) / 3
    inward = np.einsum("ij,ij->i", np.cross(v1 - v0, v2 - v0), centroid) < 0
    elements[inward] = elements[inward][:, ::-1]
    if rotation is not None:
        vertices = vertices @ np.asarray(rotation).T
    return vertices + np.asarray(center, float), elements


def sphere_mesh(radius, h, center=(0.0, 0.0, 0.0)):
    """Triangle mesh of a sphere: a refined octahedron projected on the sphere, outward oriented."""
    v = [np.array(p, float) for p in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))]
    tris = [(0, 2, 4), (2, 1, 4), (1, 3, 4), (3, 0, 4), (2, 0, 5), (1, 2, 5), (3, 1, 5), (0, 3, 5)]
    verts = np.array(v)
    elements = np.array(tris)
    while radius * np.pi / 2 / 2 ** _level(elements) > h:
        verts, elements = _refine(verts, elements)
    return radius * verts + np.asarray(center, float), elements


def body_mesh(body, h):
    """The outward triangle mesh of a :class:`~anc_audio.geometry.Body` (box, sphere, cylinder, capsule, mesh)
    with elements of about `h` metres (a mesh's own, or smaller), placed and rotated: (vertices, elements)."""
    if body.shape == "box":
        return box_mesh(body.size, h, body.center, body.rotation())
    if body.shape in ("cylinder", ROUND_CYLINDER):
        return cylinder_mesh(body.radius_yz, body.size[0], h, body.shape == ROUND_CYLINDER, body.center,
                             body.rotation())
    if body.shape == "sphere":
        return sphere_mesh(body.radius, h, body.center)
    if body.shape == "mesh":  # its own elements, each cut in m^2 where they are longer than h
        return subdivided(body.mesh.placed(body.center, body.rotation()), body.mesh.faces, body.mesh.cuts(h))
    raise ValueError(f"no mesh for a body of shape {body.shape!r}")


def with_image(vertices, elements, floor, tol=1e-3, fixed=None):
    """A body's mesh and its mirror image in a rigid floor: one scatterer in free space with the same field
    above the floor (the image method; bempp-cl has no half-space kernel).

    The image's winding is reversed (its normals point out of it too). A body resting on the floor (vertices
    within `tol` of it) becomes one closed body with its image: those vertices are put on the floor and shared
    by both halves, and the faces lying on the floor are dropped from both.

    `fixed` (a mask of the elements that stay when the body is removed: :class:`BemSolver`), when given, is
    returned too, for the elements of the result: (vertices, elements, fixed).
    """
    v = np.array(vertices, float, copy=True)
    e = np.asarray(elements)
    on = np.abs(v[:, 2] - floor.z) <= tol
    v[on, 2] = floor.z
    above = ~on[e].all(axis=1)  # the faces on the floor: inside the closed body
    e = e[above]
    n = len(v)
    image = np.where(on, np.arange(n), n + np.arange(n))  # a vertex on the floor is its own image
    elems = np.concatenate([e, image[e][:, ::-1]])
    verts = np.concatenate([v, floor.mirror(v)])
    used, elems = np.unique(elems, return_inverse=True)  # drop the vertices no face uses any more
    if fixed is None:
        return verts[used], elems.reshape(-1, 3)
    kept = np.asarray(fixed, bool)[above]
    return verts[used], elems.reshape(-1, 3), np.concatenate([kept, kept])


# How a solver's matrix is assembled: "fused" (burton_miller_matrices, several frequencies in one pass) or
# "bempp" (bempp-cl's operators, one frequency at a time: the reference it is tested and timed against).
ASSEMBLIES = ("fused", "bempp")

# The mirror symmetry of a mesh that is a body and its image in a floor (with_image), as floor_mirror finds it:
#   tests (T,) the elements above the floor; rows (R,) the dofs of the functions that live above it (those on
#   the floor included), ascending: the unknowns of the even part; images (R,) each one's mirror dof (itself
#   on the floor).
Mirror = namedtuple("Mirror", "tests rows images")


def floor_mirror(space, floor):
    """The mirror symmetry of a P1 space on a body and its image in `floor` (:func:`with_image`): a
    :class:`Mirror`; ValueError when the mesh is not its own image."""
    from scipy.spatial import cKDTree

    grid = space.grid
    verts, elems = grid.vertices.T, grid.elements.T
    l2g = np.asarray(space.local2global)
    where = np.empty((space.global_dof_count, 3))
    where[l2g.ravel()] = verts[elems].reshape(-1, 3)
    tol = 1e-9 * max(float(np.ptp(verts, axis=0).max()), 1.0)
    distance, images = cKDTree(where).query(floor.mirror(where))
    centroid = verts[elems].mean(axis=1)[:, 2]
    tests = np.flatnonzero(centroid > floor.z)
    if distance.max() > tol or 2 * len(tests) != len(elems):
        raise ValueError("BemSolver: the mesh is not its own image in the floor (with_image makes one that is)")
    rows = np.flatnonzero(where[:, 2] >= floor.z - tol)
    return Mirror(tests, rows, images[rows])


def row_of(mirror, n):
    """Each of `n` dofs' row in the system: itself without a `mirror`, else its place among the even part's
    unknowns (-1 for a dof below the floor)."""
    if mirror is None:
        return np.arange(n)
    out = np.full(n, -1)
    out[mirror.rows] = np.arange(len(mirror.rows))
    return out


def fold(matrices, mirror):
    """The even part's matrices from the rows of the upper half's functions (..., R, N): each column summed
    with its mirror's, (..., R, R) (a function on the floor is its own mirror)."""
    out = matrices[..., mirror.rows].copy()
    off = mirror.images != mirror.rows
    out[..., off] += matrices[..., mirror.images[off]]
    return out


def p1_space(vertices, elements):
    """bempp-cl's grid of a triangle mesh and its continuous piecewise-linear space: (grid, space)."""
    bempp = _bempp()
    grid = bempp.Grid(np.asarray(vertices, float).T, np.asarray(elements, np.uint32).T)
    return grid, bempp.function_space(grid, "P", 1)


def assemble(space, wavenumbers, coupling=1.0, assembly="fused", mirror=None):
    """The Burton-Miller matrices of `space` at `wavenumbers`, (J, N, N) complex, by either assembly: the fused
    one in runs of equally spaced wavenumbers, bempp-cl's one wavenumber at a time.

    With a `mirror` (:func:`floor_mirror`), the matrices of the even part, (J, R, R): the solution of a scene
    over a floor is its own mirror image (every source lit with its image), so the rows of the functions above
    the floor (their test integrals over the upper half only; a function on the floor would count both halves,
    which are equal) against the columns folded with their mirrors' (:func:`fold`) are the whole system. The
    fused assembly then integrates the upper half's test elements only: half the work, an eighth of the LU.
    """
    ks = np.atleast_1d(np.asarray(wavenumbers, float))
    if assembly == "bempp":
        bempp = _bempp()
        from bempp_cl.api.operators.boundary import helmholtz, sparse

        ident = sparse.identity(space, space, space)
        out = np.stack([np.asarray(bempp.as_matrix((0.5 * ident - helmholtz.double_layer(space, space, space, k)
                                         + coupling * 1j / k * helmholtz.hypersingular(space, space, space, k))
                                        .weak_form())) for k in ks])
        if mirror is None:
            return out
        rows = out[:, mirror.rows]
        rows[:, mirror.images == mirror.rows] /= 2  # a function on the floor: its integral over both halves
        return fold(rows, mirror)
    if assembly != "fused":
        raise ValueError(f"assembly must be one of {ASSEMBLIES}, not {assembly!r}")
    runs, start = [], 0
    while start < len(ks):  # the longest run of equal steps from each start
        end = start + min(2, len(ks) - start)
        while end < len(ks) and np.isclose(ks[end] - ks[end - 1], ks[start + 1] - ks[start], rtol=1e-9):
            end += 1
        runs.append(np.arange(start, end))
        start = end
    out = np.concatenate([burton_miller_matrices(space, ks[run], coupling, mirror) for run in runs])
    return out if mirror is None else fold(out, mirror)


def burton_miller_matrices(space, wavenumbers, coupling=1.0, mirror=None):
    """The Burton-Miller matrices 1/2 M - K + eta W (eta = coupling i / k) of a P1 space at equally spaced
    `wavenumbers`: complex (J, N, N), bempp-cl's weak forms to rounding. With a `mirror` (:func:`floor_mirror`)
    only the rows of its functions, integrated over its test elements: (J, R, N).

    Both parts in one pass over the element pairs for every wavenumber (:mod:`.bem_kernels`): the regular part
    by bempp-cl's regular rule, the element pairs that share a vertex by its singular (Duffy) rules; the mass
    matrix M of linear functions exactly.
    """
    from bempp_cl.api.integration.triangle_gauss import rule as gauss_rule
    from bempp_cl.core.singular_assembler import _SingularQuadratureRuleInterfaceGalerkin as SingularRuleArrays
    from scipy.sparse import csr_matrix

    from .bem_kernels import Elements, SingularRule, Wavenumbers, burton_miller_regular, burton_miller_singular

    ks = np.atleast_1d(np.asarray(wavenumbers, float))
    dk = ks[1] - ks[0] if len(ks) > 1 else 0.0
    if len(ks) > 1 and not np.allclose(np.diff(ks), dk, rtol=1e-9, atol=0.0):
        raise ValueError("burton_miller_matrices: the wavenumbers must be equally spaced")
    params = _bempp().DefaultParameters()
    data = space.grid.data("double")
    verts, elems = data.vertices.T, data.elements.T
    sign = np.asarray(space.normal_multipliers, float)[:, None]
    normals = data.normals * sign
    gradients = data.jac_inv_trans @ np.array([[-1.0, 1.0, 0.0], [-1.0, 0.0, 1.0]])  # E x 3 x 3: column = basis
    curls = np.cross(data.normals[:, None, :], np.swapaxes(gradients, 1, 2)) * sign[:, :, None]
    dofs = np.asarray(space.local2global, np.int64)
    mult = np.asarray(space.local_multipliers, float)
    n = space.global_dof_count
    tests = np.arange(len(elems)) if mirror is None else np.asarray(mirror.tests, np.int64)
    rows = row_of(mirror, n)[dofs]
    if (rows[tests] < 0).any():
        raise ValueError("burton_miller_matrices: a test element's function has no row")
    out = np.zeros((len(ks), n if mirror is None else len(mirror.rows), n), complex)

    xi, w = gauss_rule(params.quadrature.regular)  # 2 x Q, weights summing to 1/2
    phi = space.shapeset.evaluate(xi)[0].T  # Q x 3
    if not np.allclose(phi, np.column_stack([1 - xi[0] - xi[1], xi[0], xi[1]])):
        raise ValueError("burton_miller_matrices: the space must be continuous piecewise linear ('P', 1)")
    incidence = csr_matrix((np.ones(elems.size), (np.repeat(np.arange(len(elems)), 3), elems.ravel())),
                           shape=(len(elems), len(verts)))
    touching = (incidence @ incidence.T).tocsr()  # the elements sharing a vertex (each with itself)
    touching.sort_indices()
    v0 = verts[elems[:, 0]]
    mesh = Elements(points=v0[:, None] + np.einsum("ecd,dq->eqc", data.jacobians, xi),
                    weights=w[None, :] * data.integration_elements[:, None], normals=normals, curls=curls,
                    dofs=dofs, multipliers=mult, origins=v0, jacobians=data.jacobians,
                    integration=data.integration_elements, adjacent_ptr=touching.indptr.astype(np.int64),
                    adjacent=touching.indices.astype(np.int64), phi=phi, tests=tests, rows=rows)
    run = Wavenumbers(float(ks[0]), float(dk), float(coupling))
    burton_miller_regular(mesh, run, out)

    support = space.localised_space.support
    singular = SingularRuleArrays(space.grid, params.quadrature.singular, support, support)
    rule = SingularRule(*singular.get_arrays())
    pairs = len(rule.test_elements)
    values = np.zeros((len(ks), 9 * pairs), complex)
    burton_miller_singular(rule, mesh, run, values)
    # each pair's (a, b) entries at its elements' local functions, as bempp-cl's assemble_singular_part numbers them
    local_rows = 3 * np.repeat(singular.test_indices, 9) + np.tile(np.repeat(np.arange(3), 3), pairs)
    local_cols = 3 * np.repeat(singular.trial_indices, 9) + np.tile(np.tile(np.arange(3), 3), pairs)
    values *= mult.ravel()[local_rows] * mult.ravel()[local_cols]
    tested = np.isin(np.repeat(singular.test_indices, 9), tests)  # the pairs whose test element is integrated
    for j in range(len(ks)):
        np.add.at(out[j], (rows.ravel()[local_rows[tested]], dofs.ravel()[local_cols[tested]]), values[j, tested])

    # 1/2 M: on a triangle of area |T|, the integral of phi_a phi_b is |T| (1 + [a = b]) / 12
    local = data.integration_elements[tests, None, None] / 48.0 * (np.ones((3, 3)) + np.eye(3))[None]
    local = local * mult[tests, :, None] * mult[tests, None, :]
    for a in range(3):
        for b in range(3):
            np.add.at(out, (slice(None), rows[tests, a], dofs[tests, b]), local[:, a, b])
    return out


def _space(vertices, elements, floor, symmetric):
    """A solver's grid, space and mirror symmetry (None: without a floor, or not `symmetric`)."""
    grid, space = p1_space(vertices, elements)
    return grid, space, floor_mirror(space, floor) if floor is not None and symmetric else None


def _level(elements):
    return int(round(np.log(len(elements) / 8) / np.log(4)))


def _refine(verts, elements):
    edges = {}
    new = list(verts)

    def mid(i, j):
        key = (min(i, j), max(i, j))
        if key not in edges:
            m = verts[i] + verts[j]
            new.append(m / np.linalg.norm(m))
            edges[key] = len(new) - 1
        return edges[key]

    out = []
    for a, b, c in elements:
        ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
        out += [(a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca)]
    return np.array(new), np.array(out)


class BemSolver:
    """Burton-Miller solver for rigid bodies at one frequency.

    Parameters
    ----------
    vertices, elements : ndarray
        Outward-oriented triangle mesh of the body surface (over a `floor`: the body with its image,
        :func:`with_image`); several closed bodies (the body and loudspeaker cabinets) are one mesh.
    k : float
        Wavenumber in rad/m.
    potential_order : int
        Gauss order of the quadrature that evaluates the field at receivers;
        raise it for receivers closer to the surface than an element size.
    coupling : float
        Burton-Miller coupling eta = coupling * i / k; 0 gives the plain
        direct formulation, which fails at the interior resonances (tests).
    floor : geometry.Floor, optional
        A rigid floor: the incident field includes each source's image.
    fixed : ndarray of bool (E,), optional
        The elements that stay when the body is removed (cabinets): the removed stage's solution is theirs
        alone, the block of the same matrix on their unknowns (their Galerkin matrix exactly: a P1 function of
        a fixed vertex lives on fixed elements only, so they share no vertex with the body's).
    """

    def __init__(self, vertices, elements, k, potential_order=4, coupling=1.0, floor=None, assembly="fused",
                 fixed=None, symmetric=True):
        grid, space, mirror = _space(vertices, elements, floor, symmetric)
        self._setup(grid, space, k, assemble(space, [k], coupling, assembly, mirror)[0], potential_order, coupling,
                    floor, fixed, mirror)

    @classmethod
    def at_wavenumbers(cls, vertices, elements, wavenumbers, potential_order=4, coupling=1.0, floor=None,
                       assembly="fused", fixed=None, symmetric=True):
        """Solvers of one mesh at several wavenumbers (a list, in their order), assembled together: the
        geometry of the mesh's element pairs computed once for all of them (:func:`burton_miller_matrices`)."""
        grid, space, mirror = _space(vertices, elements, floor, symmetric)
        solvers = []
        for k, matrix in zip(wavenumbers, assemble(space, wavenumbers, coupling, assembly, mirror)):
            solver = cls.__new__(cls)
            solver._setup(grid, space, k, matrix, potential_order, coupling, floor, fixed, mirror)
            solvers.append(solver)
        return solvers

    def _setup(self, grid, space, k, matrix, potential_order, coupling, floor, fixed, mirror):
        self.floor = floor  # the mesh is then a body and its image (with_image), lit by each source and its image
        self.mirror = mirror  # the floor's symmetry, when the system is the even part's (assemble)
        self.k = float(k)
        self.grid, self.space = grid, space
        self.eta = coupling * 1j / self.k
        self.potential_order = int(potential_order)
        self.kept = None  # the fixed elements' unknowns (the removed stage's), or None: nothing stays
        l2g = np.asarray(space.local2global)
        moving = np.ones(len(l2g), bool) if fixed is None else ~np.asarray(fixed, bool)
        if not moving.all():
            self.kept = np.unique(l2g[~moving])
            if np.intersect1d(self.kept, l2g[moving]).size:
                raise ValueError("BemSolver: a fixed element shares a vertex with the body's")
            self._kept_rows = self.kept if mirror is None else np.flatnonzero(np.isin(mirror.rows, self.kept))
            self._removed_lu = lu_factor(matrix[np.ix_(self._kept_rows, self._kept_rows)], check_finite=True)
        self.body = bool(moving.any())  # False: the mesh is all fixed (cabinets without a body)
        self._lu = lu_factor(matrix, overwrite_a=True, check_finite=True) if self.body else None

    @property
    def elements(self):
        """Number of surface elements."""
        return self.grid.number_of_elements

    def surface_pressure(self, sources, stage="present"):
        """Total pressure on the surface (P1 coefficients, dofs x S) for each source, exp(-i w t) convention:
        with the body (`stage` 'present'), or on the fixed elements alone ('removed': zero on the body's
        unknowns, and everywhere when nothing is fixed)."""
        return self.surface_pressures(sources)[stage == "removed"]

    def surface_pressures(self, sources):
        """Both stages' surface pressures from one right-hand side: (present, removed), as
        :meth:`surface_pressure` gives each."""
        rhs = self._rhs(sources)
        removed = np.zeros_like(rhs)
        if self.kept is not None:
            removed[self._kept_rows] = lu_solve(self._removed_lu, rhs[self._kept_rows])
        present = lu_solve(self._lu, rhs) if self.body else removed
        return self._unfold(present), self._unfold(removed)

    def _unfold(self, even):
        """Every dof's coefficients from the system's unknowns (the even part's: each dof and its mirror)."""
        if self.mirror is None:
            return even
        out = np.zeros((self.space.global_dof_count, even.shape[1]), complex)
        out[self.mirror.rows] = even
        out[self.mirror.images] = even
        return out

    def _rhs(self, sources):
        """The right-hand side u_inc + eta du_inc/dn against each P1 function of the system (all, or the even
        part's over the upper half), unknowns x S.

        By the 6-point rule, except on elements near a point source (or its image), where the incident field
        varies within the element (a driver just in front of its cabinet's face): there each element is cut in
        4^L triangles, L from the element's size over its distance, the same rule on each.
        """
        g = self.grid
        tests = slice(None) if self.mirror is None else self.mirror.tests
        verts, elems, normals, area = g.vertices.T, g.elements.T[tests], g.normals[tests], g.volumes[tests]
        v0, v1, v2 = verts[elems[:, 0]], verts[elems[:, 1]], verts[elems[:, 2]]
        local = self._local_rhs(v0, v1, v2, normals, area, sources, _QUAD_XI, _QUAD_W)
        points = np.array([s.position for s in sources if s.kind == "point"], float).reshape(-1, 3)
        if self.floor is not None:
            points = np.concatenate([points, self.floor.mirror(points)])
        if len(points):
            centroid = (v0 + v1 + v2) / 3
            size = np.max(np.linalg.norm(np.stack([v1 - v0, v2 - v1, v0 - v2]), axis=-1), axis=0)
            distance = np.min(np.linalg.norm(centroid[:, None] - points[None], axis=-1), axis=1)
            depth = np.clip(np.ceil(np.log2(2 * size / np.maximum(distance - 0.5 * size, 1e-3 * size))), 0,
                            MAX_SUBDIVISION).astype(int)
            for level in np.unique(depth[depth > 0]):
                near = np.flatnonzero(depth == level)
                xi, w = _subdivided_rule(int(level))
                local[near] = self._local_rhs(v0[near], v1[near], v2[near], normals[near], area[near], sources,
                                              xi, w)
        l2g = np.asarray(self.space.local2global)[tests]
        n = self.space.global_dof_count
        if self.mirror is not None:
            l2g, n = row_of(self.mirror, n)[l2g], len(self.mirror.rows)
        rhs = np.zeros((n, len(sources)), complex)
        np.add.at(rhs, l2g.ravel(), local.reshape(-1, len(sources)))
        return rhs

    def _local_rhs(self, v0, v1, v2, normals, area, sources, xi, w):
        """Each element's integrals of its three P1 functions times u_inc + eta du_inc/dn: E x 3 x S."""
        basis = np.stack([1 - xi[:, 0] - xi[:, 1], xi[:, 0], xi[:, 1]], axis=1)  # Q x 3
        qp = (v0[:, None, :] + xi[None, :, 0, None] * (v1 - v0)[:, None, :]
              + xi[None, :, 1, None] * (v2 - v0)[:, None, :]).reshape(-1, 3)
        nq = len(xi)
        p = np.conj(incident(qp, sources, self.k, self.floor)).reshape(len(v0), nq, -1)
        dp = np.conj(incident_gradient(qp, sources, self.k, self.floor)).reshape(len(v0), nq, -1, 3)
        f = p + self.eta * np.einsum("eqsd,ed->eqs", dp, normals)  # E x Q x S
        return np.einsum("q,qa,eqs->eas", w, basis, f) * area[:, None, None]

    def potential_matrix(self, points, chunk=64):
        """Double-layer potential from the P1 surface coefficients to `points`: complex P x dofs.

        (D u)(x) = int dG(x, y)/dn_y u(y) dS_y with G = exp(i k r) / (4 pi r)
        (bempp-cl's convention), by Gauss quadrature of the potential order on
        every element; one matrix serves every source.
        """
        from bempp_cl.api.integration.triangle_gauss import rule

        g = self.grid
        verts, elems = g.vertices.T, g.elements.T
        l2g = np.asarray(self.space.local2global)
        xi, w = rule(self.potential_order)  # 2 x Q, weights summing to 1/2
        xi, w = xi.T, 2 * w
        basis = np.stack([1 - xi[:, 0] - xi[:, 1], xi[:, 0], xi[:, 1]], axis=1)  # Q x 3
        v0, v1, v2 = verts[elems[:, 0]], verts[elems[:, 1]], verts[elems[:, 2]]
        qp = v0[:, None] + xi[None, :, 0, None] * (v1 - v0)[:, None] + xi[None, :, 1, None] * (v2 - v0)[:, None]
        normals = g.normals
        wq = w[None, :] * g.volumes[:, None]  # E x Q
        points = np.atleast_2d(np.asarray(points, float))
        out = np.zeros((len(points), self.space.global_dof_count), complex)
        for start in range(0, len(points), chunk):
            x = points[start:start + chunk]
            d = qp[None] - x[:, None, None, :]  # P x E x Q x 3: y - x
            r = np.linalg.norm(d, axis=-1)
            dn = np.einsum("peqd,ed->peq", d, normals)
            kern = np.exp(1j * self.k * r) * (1j * self.k * r - 1) / (4 * np.pi * r**3) * dn * wq[None]
            local = np.einsum("peq,qa->pea", kern, basis)  # P x E x 3
            for a in range(3):
                np.add.at(out[start:start + chunk].T, l2g[:, a], local[:, :, a].T)
        return out

    def field(self, points, coefficients):
        """Scattered pressure at `points` (P x 3) of surface solutions (dofs x N): complex P x N, DSP convention.

        Linear in the coefficients: the field of a combination of sources is
        the field of the same combination of their surface solutions.
        """
        coefficients = np.asarray(coefficients).reshape(self.space.global_dof_count, -1)
        return np.conj(self.potential_matrix(points) @ coefficients)

    def scattered(self, points, sources):
        """Scattered pressure at `points` (P x 3) for each source: complex P x S, DSP convention."""
        return self.field(points, self.surface_pressure(sources))
