"""A wall as the scatterer: an infinite plane, rigid or lined with a porous absorber (issue 31, part 1).

The room is on the side the wall's `normal` points to, and otherwise anechoic. What the wall sends back is each
source's image (its mirror point in the plane; a plane wave's, the wave the plane reflects) weighted by the
plane-wave reflection coefficient of the surface at that ray's angle of incidence,

    R(theta) = (Z_s cos(theta) - rho c) / (Z_s cos(theta) + rho c),

Z_s the surface's impedance (locally reacting). For the rigid wall (Z_s infinite, R = 1) this is exact: the
half-space Green's function. For an absorber it is the image-source approximation of a spherical wave's
reflection, good where the source and the receiver are a few wavelengths from the surface, or the
surface is hard (|Z_s| >> rho c); near a soft surface at grazing incidence the exact field also has a surface-
and a ground-wave term it leaves out.

The absorber is a porous layer of thickness d on a rigid backing: Z_s = -j Z_c cot(k_c d), its characteristic
impedance Z_c and wavenumber k_c by Miki's model (Y. Miki, "Acoustical properties of porous materials -
Modifications of Delany-Bazley models", J. Acoust. Soc. Jpn. (E) 11(1), 19-24, 1990), in the DSP convention
exp(+j omega t) of :mod:`.sources`:

    Z_c = rho c (1 + 0.0699 X^-0.632 - j 0.107 X^-0.632),   k_c = (omega / c) (1 + 0.109 X^-0.618 - j 0.160 X^-0.618),

X = f / sigma (Hz over Pa s/m^2), which Miki fitted for 0.01 <= X <= 1 (the rig refuses a flow resistivity
that takes the band outside it).
"""

from dataclasses import dataclass

import numpy as np

from .sources import incident

MIKI_RANGE = (0.01, 1.0)  # f / sigma where Miki's model was fitted


@dataclass(frozen=True)
class Absorber:
    """A porous layer on the wall's rigid backing: its flow resistivity (Pa s/m^2) and thickness (m)."""

    flow_resistivity_pa_s_m2: float
    thickness_m: float


@dataclass(frozen=True)
class Wall:
    """An infinite plane through `point` (m) facing the room along the unit `normal`; rigid without an
    `absorber`."""

    point: tuple
    normal: tuple
    absorber: Absorber = None

    def height(self, points):
        """Signed distance of `points` (n x 3) from the plane, positive on the room's side (m)."""
        return (np.atleast_2d(np.asarray(points, float)) - np.asarray(self.point)) @ np.asarray(self.normal)

    def mirror(self, points):
        """The images of `points` (n x 3) in the plane."""
        points = np.atleast_2d(np.asarray(points, float))
        return points - 2 * self.height(points)[:, None] * np.asarray(self.normal)[None]


def miki(frequency_hz, flow_resistivity, c):
    """Miki's characteristic impedance (relative to rho c) and wavenumber (rad/m) of a porous material:
    (Z_c / (rho c), k_c), the DSP convention exp(+j omega t)."""
    x = np.asarray(frequency_hz, float) / flow_resistivity
    za, ka = x ** -0.632, x ** -0.618
    return 1 + 0.0699 * za - 0.107j * za, 2 * np.pi * np.asarray(frequency_hz, float) / c * (
        1 + 0.109 * ka - 0.160j * ka)


def surface_impedance(frequency_hz, absorber, c):
    """The layer's surface impedance on its rigid backing, relative to rho c: -j Z_c cot(k_c d)."""
    zc, kc = miki(frequency_hz, absorber.flow_resistivity_pa_s_m2, c)
    return -1j * zc / np.tan(kc * absorber.thickness_m)


def reflection(cos_theta, impedance):
    """Plane-wave reflection coefficient of a locally reacting surface of relative `impedance` at incidence
    cos(theta) from its normal (1 for a rigid wall: `impedance` None)."""
    cos_theta = np.asarray(cos_theta, float)
    if impedance is None:
        return np.ones_like(cos_theta, dtype=complex)
    return (impedance * cos_theta - 1) / (impedance * cos_theta + 1)


def reflected(points, sources, k, wall, c):
    """Pressure the wall sends back to `points` (P x 3) for each source: complex P x S (DSP convention)."""
    points = np.atleast_2d(np.asarray(points, float))
    image = incident(wall.mirror(points), sources, k)  # the free field at the receiver's image
    if wall.absorber is None:
        return image
    z = surface_impedance(k * c / (2 * np.pi), wall.absorber, c)
    hx = wall.height(points)
    out = np.empty_like(image)
    for s, src in enumerate(sources):
        if src.kind == "point":  # the ray from the source's image: its angle from the normal at the wall
            hy = wall.height(np.asarray(src.position, float)[None])[0]
            r = np.linalg.norm(wall.mirror(points) - np.asarray(src.position), axis=1)
            cos_theta = (hx + hy) / r
        else:
            cos_theta = np.full(len(points), float(np.asarray(src.position) @ np.asarray(wall.normal)))
        out[:, s] = reflection(cos_theta, z) * image[:, s]
    return out
