"""A body's surface as a closed triangle mesh (a body read from a file: :mod:`.mesh_files`).

The mesh is in its body frame, in metres, with its origin where the body's `center` goes. It is closed, a
2-manifold and outward (the reader checks and says so), which is what the geometry here relies on: the sign of
a distance comes from the winding number, the volume from the divergence theorem.
"""

import hashlib

import numpy as np


class SurfaceMesh:
    """A closed, outward triangle mesh: `vertices` (V x 3, metres, the body frame), `faces` (F x 3 int).

    `name` (its file, for messages) and `notes` (what reading it did, each line naming the file) do not take
    part in its identity: two meshes are equal when their content is (`digest`: the corners of its faces, in
    order, to a nanometre), wherever they were read from and however their vertices are numbered.
    """

    def __init__(self, vertices, faces, name="", notes=()):
        self.vertices = np.array(vertices, float)
        self.faces = np.array(faces, np.int64)
        self.vertices.setflags(write=False)
        self.faces.setflags(write=False)
        self.name = str(name)
        self.notes = tuple(notes)
        corners = np.round(self.vertices[self.faces], 9) + 0.0  # + 0.0: -0.0 is 0.0
        self.digest = hashlib.sha256(corners.tobytes()).hexdigest()

    def __eq__(self, other):
        return isinstance(other, SurfaceMesh) and other.digest == self.digest

    def __hash__(self):
        return hash(self.digest)

    def __repr__(self):
        return f"SurfaceMesh({self.name!r}, {len(self.faces)} faces, {self.digest[:12]})"

    def _corners(self):
        v = self.vertices
        return v[self.faces[:, 0]], v[self.faces[:, 1]], v[self.faces[:, 2]]

    def extents(self):
        """Edge lengths of its bounding box in the body frame (metres)."""
        return np.ptp(self.vertices, axis=0)

    def area(self):
        """Surface area in m^2."""
        a, b, c = self._corners()
        return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())

    def volume(self):
        """Enclosed volume in m^3 (positive for an outward mesh)."""
        a, b, c = self._corners()
        return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)

    def longest_edge(self):
        """The longest element edge in metres."""
        a, b, c = self._corners()
        return float(max(np.linalg.norm(b - a, axis=1).max(), np.linalg.norm(c - b, axis=1).max(),
                         np.linalg.norm(a - c, axis=1).max()))

    def cuts(self, h):
        """How many parts each element edge is cut into (m: m^2 triangles each, :func:`subdivided`) for elements
        of size `h` metres as the built-in meshes have them: no edge longer than sqrt(2) h (a square of side h
        cut along its diagonal)."""
        return max(1, int(np.ceil(self.longest_edge() / (np.sqrt(2.0) * h) - 1e-9)))

    def winding_number(self, points, chunk=64):
        """How many times the surface winds around each of `points` (n x 3, body frame): 1 inside, 0 outside
        (the solid angles of its triangles over 4 pi; Van Oosterom and Strackee's formula)."""
        points = np.atleast_2d(np.asarray(points, float))
        a, b, c = self._corners()
        out = np.empty(len(points))
        for start in range(0, len(points), chunk):
            p = points[start:start + chunk, None, :]
            x, y, z = a[None] - p, b[None] - p, c[None] - p
            lx, ly, lz = (np.linalg.norm(v, axis=-1) for v in (x, y, z))
            num = np.einsum("pfi,pfi->pf", x, np.cross(y, z))
            den = lx * ly * lz + np.einsum("pfi,pfi->pf", x, y) * lz + np.einsum("pfi,pfi->pf", x, z) * ly \
                + np.einsum("pfi,pfi->pf", y, z) * lx
            out[start:start + chunk] = 2.0 * np.arctan2(num, den).sum(axis=1) / (4.0 * np.pi)
        return out

    def distance(self, points, chunk=64):
        """Signed distance of `points` (n x 3, body frame) to the surface in metres, negative inside."""
        points = np.atleast_2d(np.asarray(points, float))
        a, b, c = self._corners()
        n = np.cross(b - a, c - a)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        out = np.empty(len(points))
        for start in range(0, len(points), chunk):
            p = points[start:start + chunk, None, :]
            height = np.einsum("pfi,fi->pf", p - a[None], n)
            foot = p - height[..., None] * n[None]
            inside = np.ones(height.shape, bool)
            for u, v in ((a, b), (b, c), (c, a)):  # the foot on the inner side of every edge
                inside &= np.einsum("pfi,fi->pf", np.cross(v - u, foot - u[None]), n) >= 0
            best = np.where(inside, np.abs(height), np.inf)
            for u, v in ((a, b), (b, c), (c, a)):  # else the nearest point of an edge
                e = v - u
                t = np.clip(np.einsum("pfi,fi->pf", p - u[None], e) / np.einsum("fi,fi->f", e, e), 0.0, 1.0)
                best = np.minimum(best, np.linalg.norm(p - (u[None] + t[..., None] * e[None]), axis=-1))
            out[start:start + chunk] = best.min(axis=1)
        return np.where(self.winding_number(points, chunk) > 0.5, -out, out)

    def placed(self, center, rotation):
        """Its vertices in the scene: rotated (body to scene) and moved to `center`."""
        return self.vertices @ np.asarray(rotation).T + np.asarray(center, float)


def subdivided(vertices, faces, m):
    """Each triangle cut into m^2 by the grid of its barycentric coordinates (the same points on an edge for
    both its triangles: merged), its winding kept: (vertices, faces). m = 1 gives the mesh itself."""
    vertices, faces = np.asarray(vertices, float), np.asarray(faces, np.int64)
    if m <= 1:
        return vertices, faces
    ij = [(i, j) for i in range(m + 1) for j in range(m + 1 - i)]
    index = {p: n for n, p in enumerate(ij)}
    up = [(index[i, j], index[i + 1, j], index[i, j + 1]) for i, j in ij if i + j < m]
    down = [(index[i + 1, j], index[i + 1, j + 1], index[i, j + 1]) for i, j in ij if i + j < m - 1]
    local = np.array(up + down)
    s = np.array([i for i, _ in ij], float)[:, None] / m
    t = np.array([j for _, j in ij], float)[:, None] / m
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    points = (a[:, None] + s[None] * (b - a)[:, None] + t[None] * (c - a)[:, None]).reshape(-1, 3)
    elems = (local[None] + len(ij) * np.arange(len(faces))[:, None, None]).reshape(-1, 3)
    merged, inverse = merge_close(points, 1e-9 * float(np.ptp(vertices, axis=0).max()))
    return merged, inverse[elems]


def merge_close(points, tol):
    """Points within `tol` of each other (chains of them) as one, the first of each kept: (merged, inverse),
    points[i] becoming merged[inverse[i]]."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    points = np.asarray(points, float)
    pairs = cKDTree(points).query_pairs(tol, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(points), len(points)))
    _, label = connected_components(graph, directed=False)
    _, first, inverse = np.unique(label, return_index=True, return_inverse=True)
    order = np.argsort(first)  # the merged points in the order of their first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return points[first[order]], rank[inverse.ravel()]
