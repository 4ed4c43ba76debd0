"""Free-field sources: monopoles and plane waves, with their incident fields.

A monopole's strength is its volume acceleration (m^3/s^2): its free-field
pressure is rho * qdot / (4 pi r), delayed by r / c, a flat spectrum. A plane
wave's strength is its complex pressure amplitude at the origin of the scene.
"""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Source:
    """One source of a scene.

    Parameters
    ----------
    kind : {'point', 'plane_wave'}
    position : tuple of float
        Point source: its position in metres. Plane wave: a unit vector
        pointing towards where the wave comes from.
    scale : float
        Pressure per unit drive: rho for a monopole driven by its volume
        acceleration, or the amplitude in Pa of a plane wave at the origin.
    """

    kind: str
    position: tuple
    scale: float = 1.0

    def free_delay_s(self, points, c):
        """Propagation delay from the source to `points` in seconds (negative upstream of a plane wave's origin)."""
        points = np.atleast_2d(points)
        if self.kind == "point":
            return np.linalg.norm(points - np.asarray(self.position), axis=1) / c
        return -(points @ np.asarray(self.position)) / c


def incident(points, sources, k, floor=None):
    """Pressure at `points` (P x 3) of each source without the body: complex P x S.

    Parameters
    ----------
    points : array_like, shape (P, 3)
    sources : sequence of Source
    k : float
        Wavenumber omega / c in rad/m.
    floor : geometry.Floor, optional
        A rigid floor: each source's field then adds its image's, the free field at the receiver's image
        (a point source's image at its mirror point; a plane wave's, the wave the floor reflects).
    """
    points = np.atleast_2d(np.asarray(points, float))
    if floor is not None:
        return incident(points, sources, k) + incident(floor.mirror(points), sources, k)
    out = np.empty((len(points), len(sources)), complex)
    for s, src in enumerate(sources):
        if src.kind == "point":
            r = np.linalg.norm(points - np.asarray(src.position), axis=1)
            out[:, s] = src.scale * np.exp(-1j * k * r) / (4 * np.pi * r)
        else:
            out[:, s] = src.scale * np.exp(1j * k * (points @ np.asarray(src.position)))
    return out


def incident_gradient(points, sources, k, floor=None):
    """Gradient of :func:`incident`: complex P x S x 3."""
    points = np.atleast_2d(np.asarray(points, float))
    if floor is not None:  # d/dx of p(M x) is M (grad p)(M x), M the mirror
        image = incident_gradient(floor.mirror(points), sources, k)
        image[..., 2] *= -1
        return incident_gradient(points, sources, k) + image
    out = np.empty((len(points), len(sources), 3), complex)
    for s, src in enumerate(sources):
        if src.kind == "point":
            d = points - np.asarray(src.position)
            r = np.linalg.norm(d, axis=1)
            p = src.scale * np.exp(-1j * k * r) / (4 * np.pi * r)
            out[:, s, :] = (p * (-1j * k - 1.0 / r) / r)[:, None] * d
        else:
            u = np.asarray(src.position)
            p = src.scale * np.exp(1j * k * (points @ u))
            out[:, s, :] = (1j * k * p)[:, None] * u[None, :]
    return out
