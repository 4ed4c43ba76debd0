"""A body's mesh from a file (`scene.body: {shape: mesh, file: PATH, units: ...}`), checked as a BEM needs it.

STL (ASCII and binary), OBJ and PLY are read by trimesh, gmsh's .msh by meshio (bempp-cl's own reader); both
are the extra 'mesh'. What a CAD export brings is then answered in one line naming the file, before any solve:

- refused: not closed (its open edges: how many, and where), not a 2-manifold (edges of more than two faces),
  inconsistent winding (an edge its two faces traverse the same way), no volume, an implausible size for its
  units ("did you mean units: mm?"), more elements than a dense BEM takes;
- mended and said (:attr:`SurfaceMesh.notes`): duplicate seam vertices merged (an STL stores every triangle's
  own corners), degenerate triangles dropped, a body whose normals point inwards flipped, several separate
  bodies (they scatter together).
Too coarse elements for the scene's band are the rig's to say (it knows the band): :meth:`SurfaceMesh.cuts`.
"""

from pathlib import Path

import numpy as np

from .errors import RigError
from .surface_mesh import SurfaceMesh, merge_close

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
FORMATS = (".stl", ".obj", ".ply", ".msh")
# A body's largest extent that a rig may hold, in metres: outside it the units are likely wrong.
PLAUSIBLE_M = (0.005, 50.0)
# The most elements a mesh may have, read or refined (a dense BEM of a body and its image over a floor).
MAX_MESH_ELEMENTS = 8000
# Vertices closer than this (relative to the body's extent) are one; triangles of less area (relative to the
# extent squared) are degenerate.
MERGE_TOLERANCE = 1e-6
DEGENERATE_AREA = 1e-12


def read(path, units="m"):
    """The checked :class:`SurfaceMesh` of a file, in metres (its origin the body's centre): RigError in one
    line naming the file for what a BEM cannot take."""
    path = Path(path)
    name = str(path)

    def fail(message):
        raise RigError(f"{name}: {message}")

    if units not in UNITS:
        fail(f"units {units!r} is not one of: {', '.join(UNITS)}")
    vertices, faces = _raw(path)
    if len(faces) > MAX_MESH_ELEMENTS:  # before any work on it: a CAD export of millions takes long to merge
        fail(f"{len(faces)} elements: a dense BEM takes at most {MAX_MESH_ELEMENTS} (decimate it)")
    if len(faces) == 0 and path.stat().st_size > 0:
        fail(f"not a readable {path.suffix[1:].upper()} file (no triangles in it: truncated, or not that format)")
    used, faces = np.unique(faces, return_inverse=True)  # the vertices no face uses are not the body's
    scale = UNITS[units]
    vertices, faces = vertices[used] * scale, faces.reshape(-1, 3)
    notes = []

    def where(points):
        return "(" + ", ".join(f"{v / scale:.4g}" for v in points) + f") {units}"

    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        fail(f"{int(bad.sum())} vertices with coordinates that are not numbers (NaN or infinite), the first "
             f"vertex {int(np.flatnonzero(bad)[0])}")
    extent = float(np.ptp(vertices, axis=0).max()) if len(vertices) else 0.0
    if not len(faces) or extent == 0.0:
        fail("no triangles with any extent: a body's closed surface is needed")
    low, high = PLAUSIBLE_M
    if not low <= extent <= high:
        guess = min(UNITS, key=lambda u: abs(np.log(extent / scale * UNITS[u])))  # the nearest to a metre
        size = extent / scale * UNITS[guess]
        hint = f": did you mean units: {guess}? ({size:.3g} m)" if guess != units and low <= size <= high else ""
        fail(f"a body {extent:.4g} m across in units: {units} is implausible for a rig (between {low * 1e3:g} mm "
             f"and {high:g} m){hint}")
    merged, inverse = merge_close(vertices, MERGE_TOLERANCE * extent)
    if len(merged) < len(vertices):
        notes.append(f"{name}: merged {len(vertices) - len(merged)} duplicate vertices (the triangles' shared "
                     f"corners, within {MERGE_TOLERANCE * extent * 1e3:.2g} mm)")
    vertices, faces = merged, inverse[faces]
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    degenerate = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1) <= DEGENERATE_AREA * extent ** 2
    if degenerate.any():
        notes.append(f"{name}: dropped {int(degenerate.sum())} degenerate triangles (no area)")
        faces = faces[~degenerate]
    used, faces = np.unique(faces, return_inverse=True)
    vertices, faces = vertices[used], faces.reshape(-1, 3)

    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    undirected, index, count = np.unique(np.sort(directed, axis=1), axis=0, return_inverse=True,
                                         return_counts=True)
    index = index.ravel()
    open_edges = np.flatnonzero(count == 1)
    if open_edges.size:
        first = vertices[undirected[open_edges[0]]]
        fail(f"not closed: {open_edges.size} open edges (of one face only), the first from {where(first[0])} to "
             f"{where(first[1])}: a BEM body is a closed surface (close its holes)")
    shared = np.flatnonzero(count > 2)
    if shared.size:
        fail(f"not a 2-manifold: {shared.size} edges of more than two faces, the first from "
             f"{where(vertices[undirected[shared[0]]][0])} to {where(vertices[undirected[shared[0]]][1])}")
    forward = directed[:, 0] < directed[:, 1]  # each edge's two faces: one forward, one backward when consistent
    same = np.flatnonzero(np.bincount(index, weights=forward, minlength=len(undirected)) != 1)
    if same.size:
        fail(f"inconsistent winding: {same.size} edges traversed the same way by both their faces, the first "
             f"from {where(vertices[undirected[same[0]]][0])} to {where(vertices[undirected[same[0]]][1])}: "
             f"re-export it with consistent normals")

    bow_ties = _bow_ties(faces, index)
    if bow_ties.size:
        fail(f"not a 2-manifold: {bow_ties.size} vertices where surfaces touch only at a point, the first at "
             f"{where(vertices[bow_ties[0]])}")
    bodies = _components(faces, len(vertices))
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    volume = np.bincount(bodies, weights=np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0)
    if np.any(np.abs(volume) <= 1e-9 * extent ** 3):
        fail("a body of it encloses no volume")
    if bodies.max() > 0:
        _check_apart(vertices, faces, bodies, fail, where)
        notes.append(f"{name}: {bodies.max() + 1} separate bodies (they scatter together)")
    inward = volume[bodies] < 0
    if inward.any():
        faces = np.where(inward[:, None], faces[:, ::-1], faces)
        flipped = int(np.sum(volume < 0))
        notes.append(f"{name}: its normals pointed inwards" + (f" on {flipped} of its bodies" if len(volume) > 1
                                                               else "") + ": flipped")
    if len(faces) > MAX_MESH_ELEMENTS:
        fail(f"{len(faces)} elements: a dense BEM takes at most {MAX_MESH_ELEMENTS} (decimate it)")
    middle = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    if np.linalg.norm(middle) > extent:  # a CAD export in its assembly's coordinates
        notes.append(f"{name}: its origin, which the rig's center places, is {np.linalg.norm(middle):.3g} m from "
                     f"the body's middle {where(middle)}: a body {extent:.3g} m across")
    return SurfaceMesh(vertices, faces, name, notes)


def refinement(mesh, top_hz, speed_of_sound, per_wavelength):
    """What the scene's band does to a mesh's elements: the line that says it (None when they are fine enough
    at its top), RigError naming the file when cutting them would make more than MAX_MESH_ELEMENTS. The BEM cuts
    them at each frequency as it needs (:meth:`SurfaceMesh.cuts`; the facets stay, the file's geometry)."""
    h = speed_of_sound / top_hz / per_wavelength
    m = mesh.cuts(h)
    if m == 1:
        return None
    edge = np.sqrt(2.0) * h  # the longest edge of elements of size h (SurfaceMesh.cuts)
    need = (f"its elements (edges up to {1e3 * mesh.longest_edge():.3g} mm) are coarser than {per_wavelength:g} per "
            f"wavelength at {top_hz:g} Hz need (edges up to {1e3 * edge:.3g} mm)")
    elements = len(mesh.faces) * m * m
    if elements > MAX_MESH_ELEMENTS:
        raise RigError(f"{mesh.name}: {need}, and cutting each in {m * m} would make {elements} elements (at most "
                       f"{MAX_MESH_ELEMENTS}): mesh it with edges of at most {1e3 * edge:.3g} mm")
    return f"{mesh.name}: {need}: the BEM cuts each in up to {m * m} ({elements} elements at the band's top)"


def _raw(path):
    """(vertices, faces) as the file stores them."""
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise RigError(f"{path}: a mesh file is one of {', '.join(FORMATS)}, not {suffix or 'a name without one'!r}")
    if path.is_dir():
        raise RigError(f"{path}: a folder, not a mesh file")
    if not path.is_file():
        raise RigError(f"{path}: no such mesh file" + (" (a link to nothing)" if path.is_symlink() else ""))
    try:
        if suffix == ".msh":
            import meshio

            try:
                m = meshio.read(path, file_format="gmsh")
            except SystemExit:  # meshio exits when no reader takes the file
                raise RigError(f"{path}: not a readable MSH file (not gmsh's format)") from None
            quads = [block.data for block in m.cells if block.type == "quad"]  # each cut along a diagonal
            faces = [block.data for block in m.cells if block.type == "triangle"] + \
                [q[:, [0, 1, 2]] for q in quads] + [q[:, [0, 2, 3]] for q in quads]
            if not faces:
                raise RigError(f"{path}: no triangles in it (a surface mesh is needed, not "
                               f"{', '.join(sorted({b.type for b in m.cells})) or 'nothing'})")
            return np.asarray(m.points, float)[:, :3], np.concatenate(faces).astype(np.int64)
        import trimesh

        m = trimesh.load(path, force="mesh", process=False)
        return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64).reshape(-1, 3)
    except ImportError as exc:
        raise RigError(f"{path}: reading a mesh needs the extra 'mesh': pip install 'anc-audio[mesh]' ({exc})") \
            from None
    except RigError:
        raise
    except Exception as exc:  # the readers raise what their parsers do
        raise RigError(f"{path}: not a readable {suffix[1:].upper()} file ({type(exc).__name__}: "
                       f"{str(exc).splitlines()[0] if str(exc) else 'no detail'})") from None


def _wedges(faces, index):
    """Each corner of each face (a wedge, numbered 3 face + corner) joined to the corner of the same vertex in
    the face across each of its two edges (a consistently wound closed mesh: each edge once each way): the
    connected components' labels, one per wedge. A vertex whose wedges fall in more than one component is where
    separate sheets of surface touch."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(faces)
    order = np.argsort(index, kind="stable")  # the two directed edges of each undirected one, side by side
    first, second = order[0::2], order[1::2]
    f1, k1, f2, k2 = first % n, first // n, second % n, second // n  # face, and the block = the start corner
    # first runs a -> b from corner k1 of f1; second runs b -> a from corner k2 of f2
    rows = np.concatenate([3 * f1 + k1, 3 * f1 + (k1 + 1) % 3])
    cols = np.concatenate([3 * f2 + (k2 + 1) % 3, 3 * f2 + k2])
    graph = coo_matrix((np.ones(rows.size), (rows, cols)), shape=(3 * n, 3 * n))
    return connected_components(graph, directed=False)[1]


def _bow_ties(faces, index):
    """The vertices with more than one fan of faces (one each on a 2-manifold)."""
    pairs = np.unique(np.stack([faces.ravel(), _wedges(faces, index)], axis=1), axis=0)
    return np.flatnonzero(np.bincount(pairs[:, 0]) > 1)


def _check_apart(vertices, faces, bodies, fail, where):
    """Refuse separate bodies of which one is inside another (a shell in a shell: a cavity, or a solid in a
    solid) or that cross: a vertex of one inside another (by its winding number)."""
    from .surface_mesh import SurfaceMesh

    for i in range(bodies.max() + 1):
        own = np.unique(faces[bodies == i])
        others = SurfaceMesh(vertices, faces[bodies != i])
        inside = np.flatnonzero(np.abs(others.winding_number(vertices[own])) > 0.5)
        if inside.size:
            fail(f"its separate bodies overlap: {inside.size} vertices of one are inside another (a cavity, a "
                 f"solid in a solid, or bodies that cross), the first at {where(vertices[own[inside[0]]])}: a BEM "
                 f"body is one closed surface each, apart")


def _components(faces, n_vertices):
    """The separate body of each face (faces joined by a shared vertex), numbered from 0."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    rows = np.repeat(np.arange(len(faces)), 3)
    incidence = coo_matrix((np.ones(rows.size), (rows, faces.ravel())), shape=(len(faces), n_vertices)).tocsr()
    _, label = connected_components(incidence @ incidence.T, directed=False)
    return label
