"""Free field and the rigid sphere's exact series: physics that must hold."""

import numpy as np
import pytest

from anc_audio.acoustics import sphere
from anc_audio.acoustics.sources import Source, incident, incident_gradient

RNG = np.random.default_rng(7)
SOURCES = [Source("point", (0.3, -0.2, 2.5), 1.204), Source("plane_wave", (1.0, 0.0, 0.0), 1.0),
           Source("plane_wave", tuple(np.array([0.3, 0.5, -0.4]) / np.linalg.norm([0.3, 0.5, -0.4])), 0.7)]


def _unit(n):
    v = RNG.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_monopole_is_rho_over_4_pi_r_delayed():
    k, r = 2 * np.pi * 280 / 343.2, 1.7
    p = incident([[r, 0, 0]], [Source("point", (0, 0, 0), 1.204)], k)[0, 0]
    assert p == pytest.approx(1.204 / (4 * np.pi * r) * np.exp(-1j * k * r))


def test_plane_wave_from_plus_x_reaches_plus_x_first():
    k = 2 * np.pi * 100 / 343.2
    src = [Source("plane_wave", (1.0, 0.0, 0.0), 1.0)]
    p = incident([[1.0, 0, 0], [-1.0, 0, 0]], src, k)[:, 0]
    # DSP convention: exp(-j w tau); at x = +1 the wave is early by 1/c
    assert np.angle(p[0]) == pytest.approx(k * 1.0)
    assert np.angle(p[1]) == pytest.approx(-k * 1.0)
    assert src[0].free_delay_s([[1.0, 0, 0]], 343.2)[0] == pytest.approx(-1.0 / 343.2)


def test_incident_gradient_matches_finite_differences():
    k, h = 3.1, 1e-6
    pts = RNG.normal(size=(5, 3)) + np.array([0, 0, -1.0])
    g = incident_gradient(pts, SOURCES, k)
    for axis in range(3):
        dp = np.zeros(3)
        dp[axis] = h
        fd = (incident(pts + dp, SOURCES, k) - incident(pts - dp, SOURCES, k)) / (2 * h)
        assert np.allclose(g[:, :, axis], fd, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("center", [(0.0, 0.0, 0.0), (0.7, -0.3, 0.2)])
@pytest.mark.parametrize("ka", [0.3, 1.0, 3.0, 8.0])
def test_sphere_total_field_has_zero_normal_derivative_on_the_surface(ka, center):
    """Rigid: on the surface of a sphere anywhere (a plane wave's phase at its centre included)."""
    a, h = 0.5, 1e-5
    k = ka / a
    d = _unit(6)
    p = [sphere.total((a + i * h) * d + center, SOURCES, k, a, center) for i in range(3)]
    dpdr = (-3 * p[0] + 4 * p[1] - p[2]) / (2 * h)
    q = [incident((a + i * h) * d + center, SOURCES, k) for i in range(3)]
    dqdr = (-3 * q[0] + 4 * q[1] - q[2]) / (2 * h)
    assert np.max(np.abs(dpdr)) < 1e-5 * np.max(np.abs(dqdr))


def test_sphere_reciprocity_between_point_sources():
    k, a, c = 4.0, 0.6, np.array([0.1, -0.2, 0.05])
    pts = c + 0.6 * (1.2 + RNG.uniform(0, 2, size=(4, 1))) * _unit(4)
    srcs = [Source("point", tuple(p), 1.0) for p in pts]
    s = sphere.scattered(pts, srcs, k, a, c)
    off = ~np.eye(4, dtype=bool)
    assert np.allclose(s[off], s.T[off], rtol=1e-10)


def test_sphere_scattering_vanishes_as_the_radius_goes_to_zero():
    k = 2 * np.pi * 280 / 343.2
    pts = 0.8 * _unit(5)
    ratios = []
    for a in (1e-1, 1e-2, 1e-3):
        s = sphere.scattered(pts, SOURCES, k, a)
        ratios.append(np.max(np.abs(s) / np.abs(incident(pts, SOURCES, k))))
        assert np.allclose(sphere.total(pts, SOURCES, k, a), incident(pts, SOURCES, k), rtol=2 * ratios[-1] + 1e-12)
    # Rayleigh scattering: the scattered field falls as (ka)^3
    assert ratios[2] / ratios[1] == pytest.approx(1e-3, rel=0.02)
    assert ratios[2] < 1e-5


def test_sphere_plane_wave_matches_a_distant_point_source():
    # a point source far away looks like a plane wave from its direction
    k, a, far = 3.0, 0.5, 4000.0
    pts = 0.9 * _unit(4)
    pw = sphere.scattered(pts, [Source("plane_wave", (0.0, 1.0, 0.0), 1.0)], k, a)
    scale = 4 * np.pi * far * np.exp(1j * k * far)  # unit amplitude and zero phase at the origin
    ps = sphere.scattered(pts, [Source("point", (0.0, far, 0.0), 1.0)], k, a) * scale
    assert np.allclose(pw, ps, rtol=2e-3)
