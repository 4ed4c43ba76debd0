"""Scattering by a rigid sphere: the exact series.

Used to validate the BEM and as a fast exact body for tests. The textbook
formulas use exp(-i w t); the result is conjugated to the DSP convention here.
"""

import numpy as np
from scipy.special import eval_legendre, spherical_jn, spherical_yn

from .sources import incident


def scattered(points, sources, k, radius, center=(0.0, 0.0, 0.0), tol=1e-12, n_max=3000):
    """Pressure scattered by a rigid sphere at `points` (P x 3) for each source: complex P x S.

    Parameters
    ----------
    points : array_like, shape (P, 3)
        Receivers outside the sphere, in metres.
    sources : sequence of Source
        Point sources outside the sphere, or plane waves.
    k : float
        Wavenumber in rad/m.
    radius : float
        Sphere radius in metres.
    center : sequence of 3 float
    tol : float
        The series stops when the terms fall below `tol` times the sum.
    """
    c = np.asarray(center, float)
    pts = np.atleast_2d(np.asarray(points, float)) - c
    r = np.linalg.norm(pts, axis=1)
    ka = k * radius
    n_all = np.arange(n_max + 1)
    # Neumann coefficient j_n'(ka) / h_n'(ka), h = h^(1) (exp(-i w t) convention)
    with np.errstate(over="ignore", invalid="ignore"):
        coef = spherical_jn(n_all, ka, True) / (spherical_jn(n_all, ka, True) + 1j * spherical_yn(n_all, ka, True))
    out = np.empty((len(pts), len(sources)), complex)
    for s, src in enumerate(sources):
        if src.kind == "point":
            r0v = np.asarray(src.position, float) - c
            r0 = np.linalg.norm(r0v)
            cosg = pts @ r0v / (r * r0)
            pref = 1j * k / (4 * np.pi)
        else:
            cosg = -(pts @ np.asarray(src.position)) / r  # cosine to the propagation direction
            pref = 1.0
        total = np.zeros(len(pts), complex)
        for n in n_all:
            with np.errstate(over="ignore", invalid="ignore"):
                h_r = spherical_jn(n, k * r) + 1j * spherical_yn(n, k * r)
                if src.kind == "point":
                    radial = (spherical_jn(n, k * r0) + 1j * spherical_yn(n, k * r0)) * h_r
                    term = -(2 * n + 1) * coef[n] * radial * eval_legendre(n, cosg)
                else:
                    term = -(2 * n + 1) * (1j**n) * coef[n] * h_r * eval_legendre(n, cosg)
            if not np.all(np.isfinite(term)):
                break
            total += term
            if n > ka + 5 and np.all(np.abs(term) <= tol * np.maximum(np.abs(total), 1e-300)):
                break
        out[:, s] = np.conj(pref * total) * src.scale
        if src.kind != "point":  # the series is the wave's of unit amplitude at the centre: its phase there
            out[:, s] *= incident(c[None], [src], k)[0, 0] / src.scale
    return out


def total(points, sources, k, radius, center=(0.0, 0.0, 0.0)):
    """Total pressure (incident plus scattered) around a rigid sphere: complex P x S."""
    return incident(points, sources, k) + scattered(points, sources, k, radius, center)
