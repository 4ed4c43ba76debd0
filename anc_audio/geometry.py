"""Geometry of a scene: the rigid body and the generators of transducer positions.

Positions are in metres in a right-handed frame, z up. A body is placed by its
centre and a rotation given as intrinsic z-y'-x'' Euler angles (yaw, pitch,
roll) in degrees. Azimuths are measured from +x towards +y.
"""

from dataclasses import dataclass

import numpy as np

BODY_SHAPES = ("none", "sphere", "box", "cylinder", "mesh", "wall")  # a rig's scene.body.shape
ROUND_CYLINDER = "capsule"  # the Body of a cylinder with round caps (caps: round)


@dataclass(frozen=True)
class Body:
    """A rigid scattering body.

    Parameters
    ----------
    shape : {'none', 'sphere', 'box', 'cylinder', 'capsule', 'mesh', 'wall'}
        A cylinder has flat caps, a capsule round ones (hemispheres); their axis is the body frame's x.
    size : tuple of float
        Box edge lengths (x, y, z) in metres in the body frame; for a sphere
        its diameter three times; for a cylinder or a capsule its length (end to end) and its diameter
        twice; for a mesh its bounding box's edges.
    center : tuple of float
        Position of the centre in metres.
    rotation_deg : tuple of float
        Yaw, pitch and roll in degrees.
    mesh : surface_mesh.SurfaceMesh, optional
        A mesh body's surface in its body frame (its origin at `center`).
    wall : acoustics.wall.Wall, optional
        A wall's plane (through `center`), its normal and its absorber.
    """

    shape: str = "none"
    size: tuple = (0.0, 0.0, 0.0)
    center: tuple = (0.0, 0.0, 0.0)
    rotation_deg: tuple = (0.0, 0.0, 0.0)
    mesh: object = None
    wall: object = None

    @property
    def radius(self):
        """Radius of a sphere in metres."""
        return 0.5 * self.size[0]

    def rotation(self):
        """Rotation matrix from the body frame to the scene frame."""
        return rotation_matrix(self.rotation_deg)

    def to_body_frame(self, points):
        """Coordinates of scene `points` (n x 3) in the body frame."""
        return (np.asarray(points, float) - np.asarray(self.center)) @ self.rotation()

    def distance(self, points):
        """Signed distance of `points` (n x 3) to the surface in metres, negative inside."""
        local = self.to_body_frame(np.atleast_2d(points))
        if self.shape == "none":
            return np.full(len(local), np.inf)
        if self.shape == "sphere":
            return np.linalg.norm(local, axis=1) - self.radius
        if self.shape == "mesh":
            return self.mesh.distance(local)
        if self.shape == "wall":  # behind it is "inside"
            return self.wall.height(points)
        if self.shape == ROUND_CYLINDER:  # the distance to its axis segment, less the radius
            half = 0.5 * self.size[0] - self.radius_yz
            nearest = np.column_stack([np.clip(local[:, 0], -half, half), np.zeros((len(local), 2))])
            return np.linalg.norm(local - nearest, axis=1) - self.radius_yz
        if self.shape == "cylinder":
            q = np.column_stack([np.abs(local[:, 0]) - 0.5 * self.size[0],
                                 np.linalg.norm(local[:, 1:], axis=1) - self.radius_yz])
        else:
            q = np.abs(local) - 0.5 * np.asarray(self.size)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        inside = np.minimum(q.max(axis=1), 0.0)
        return outside + inside

    @property
    def radius_yz(self):
        """Radius of a cylinder or a capsule (about its axis, the body frame's x) in metres."""
        return 0.5 * self.size[1]

    def area(self):
        """Surface area in m^2."""
        if self.shape == "sphere":
            return 4 * np.pi * self.radius ** 2
        if self.shape == "mesh":
            return self.mesh.area()
        if self.shape in ("cylinder", ROUND_CYLINDER):
            r, length = self.radius_yz, self.size[0]
            return 2 * np.pi * r * length + 2 * np.pi * r ** 2 if self.shape == "cylinder" else \
                2 * np.pi * r * (length - 2 * r) + 4 * np.pi * r ** 2
        a, b, c = self.size
        return 2 * (a * b + b * c + a * c)

    def lowest_z(self):
        """Height of the body's lowest point in metres (+inf without a body)."""
        if self.shape == "none":
            return np.inf
        if self.shape == "sphere":
            return self.center[2] - self.radius
        if self.shape == "mesh":
            return float(self.mesh.placed(self.center, self.rotation())[:, 2].min())
        if self.shape == "wall":
            return -np.inf
        up = self.rotation()[2]  # the body frame's axes' heights
        if self.shape == "cylinder":
            return self.center[2] - 0.5 * self.size[0] * abs(up[0]) - self.radius_yz * float(np.hypot(up[1], up[2]))
        if self.shape == ROUND_CYLINDER:
            return self.center[2] - (0.5 * self.size[0] - self.radius_yz) * abs(up[0]) - self.radius_yz
        return self.center[2] - 0.5 * float(np.abs(up) @ np.asarray(self.size))


@dataclass(frozen=True)
class Floor:
    """A rigid infinite plane z = `z` (metres) under the scene: exact by the image method.

    The half-space Green's function is G(x, y) + G(x, y'), y' the image of y in the plane: the field of any
    source over the floor is its free field plus that free field taken at the image of the receiver.
    """

    z: float

    def mirror(self, points):
        """The images of `points` (n x 3) in the plane."""
        out = np.array(points, float, copy=True)
        out[..., 2] = 2 * self.z - out[..., 2]
        return out


def rotation_matrix(rotation_deg):
    """Rotation matrix of intrinsic z-y'-x'' Euler angles (yaw, pitch, roll) in degrees."""
    yaw, pitch, roll = np.radians(rotation_deg)
    cz, sz = np.cos(yaw), np.sin(yaw)
    cy, sy = np.cos(pitch), np.sin(pitch)
    cx, sx = np.cos(roll), np.sin(roll)
    rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    return rz @ ry @ rx


def direction(azimuth_deg, elevation_deg=0.0):
    """Unit vector pointing towards azimuth and elevation given in degrees."""
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def arc(radius, count, start_deg=0.0, stop_deg=360.0, center=(0.0, 0.0, 0.0)):
    """`count` points on a horizontal arc around `center`.

    Both ends are included, except on a full circle where the last point
    would repeat the first.
    """
    full = np.isclose(abs(stop_deg - start_deg), 360.0)
    az = np.radians(np.linspace(start_deg, stop_deg, count, endpoint=not full))
    pts = np.stack([radius * np.cos(az), radius * np.sin(az), np.zeros(count)], axis=1)
    return pts + np.asarray(center, float)


def contour(body, offset, count, z=0.0, start_deg=-180.0, stop_deg=180.0):
    """`count` points at distance `offset` from the body, in the horizontal plane at height `z`.

    The points lie on the curve parallel to the body's cross-section (a
    rounded rectangle for a box, a circle for a sphere), evenly spaced along
    its length between the azimuths `start_deg` and `stop_deg` seen from the
    body centre. The body may only be rotated about z.
    """
    if body.shape == "sphere":
        dz = z - body.center[2]
        r = np.sqrt(max(body.radius**2 - dz**2, 0.0)) + offset
        c = (body.center[0], body.center[1], z)
        return arc(r, count, start_deg, stop_deg, c)
    yaw = body.rotation_deg[0]
    half = 0.5 * np.asarray(body.size[:2], float)
    samples = _rounded_rectangle(half, offset, 20000)
    local_az = np.degrees(np.arctan2(samples[:, 1], samples[:, 0]))
    full = np.isclose(abs(stop_deg - start_deg), 360.0)
    # arc length from the start azimuth, travelling counter-clockwise
    rel = np.mod(local_az - (start_deg - yaw), 360.0)
    span = 360.0 if full else np.mod(stop_deg - start_deg, 360.0) or 360.0
    order = np.argsort(rel)
    rel, samples = rel[order], samples[order]
    keep = rel <= span + 1e-9
    rel, samples = rel[keep], samples[keep]
    seg = np.linalg.norm(np.diff(samples, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    length = s[-1] + (np.linalg.norm(samples[0] - samples[-1]) if full else 0.0)
    targets = np.linspace(0.0, length, count, endpoint=not full)
    xy = np.stack([np.interp(targets, s, samples[:, 0]), np.interp(targets, s, samples[:, 1])], axis=1)
    local = np.column_stack([xy, np.full(count, z - body.center[2])])
    pts = local @ rotation_matrix((yaw, 0.0, 0.0)).T
    pts[:, :2] += np.asarray(body.center[:2])
    pts[:, 2] = z
    return pts


def _rounded_rectangle(half, offset, n):
    """`n` samples, evenly spaced by length, of the curve at `offset` outside a rectangle."""
    t = np.linspace(-np.pi, np.pi, 4 * n, endpoint=False)
    d = np.stack([np.cos(t), np.sin(t)], axis=1)
    # support point of the rectangle in direction d, pushed out by offset along d:
    # quarter circles at the corners, straight sides between consecutive samples
    closed = np.sign(d) * half + offset * d
    closed = np.vstack([closed, closed[:1]])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    u = np.linspace(0.0, s[-1], n, endpoint=False)
    return np.stack([np.interp(u, s, closed[:, 0]), np.interp(u, s, closed[:, 1])], axis=1)


def lattice(size, counts, center=(0.0, 0.0, 0.0), rotation_deg=(0.0, 0.0, 0.0)):
    """Regular grid of points on the surface of a box.

    Parameters
    ----------
    size : sequence of 3 float
        Edge lengths of the box carrying the points, in metres.
    counts : sequence of 3 int
        Points along each edge, corners included; the total is
        ``nx*ny*nz - (nx-2)*(ny-2)*(nz-2)``.
    center, rotation_deg
        Placement of that box, as for a body.
    """
    axes = [np.linspace(-0.5 * s, 0.5 * s, n) if n > 1 else np.zeros(1) for s, n in zip(size, counts)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    on_surface = np.zeros(len(grid), bool)
    for i, a in enumerate(axes):
        on_surface |= np.isclose(grid[:, i], a[0]) | np.isclose(grid[:, i], a[-1])
    pts = grid[on_surface]
    return pts @ rotation_matrix(rotation_deg).T + np.asarray(center, float)


def lattice_count(counts):
    """Number of points that :func:`lattice` puts on a box surface."""
    nx, ny, nz = counts
    return nx * ny * nz - max(nx - 2, 0) * max(ny - 2, 0) * max(nz - 2, 0)
