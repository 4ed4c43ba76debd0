"""Tikhonov identification of G and the optimal control, against plain NumPy references."""

import numpy as np
import pytest

from anc_audio.calibration.identify import estimation_error, gcv_lambda, identify, tikhonov
from anc_audio.control.optimum import optimal_control, residual
from anc_audio.errors import CalibrationError

RNG = np.random.default_rng(11)


def _c(*shape):
    return RNG.normal(size=shape) + 1j * RNG.normal(size=shape)


def test_tikhonov_is_the_regularised_least_squares_solution():
    T_in, S_out, lam = _c(8, 12), _c(5, 12), 0.7
    G = tikhonov(T_in, S_out, lam).G
    # reference: minimise ||G T - S||^2 + lam^2 ||G||^2 row by row as a stacked least-squares problem
    A = np.vstack([T_in.T, lam * np.eye(8)])
    for m in range(5):
        b = np.concatenate([S_out[m], np.zeros(8)])
        ref = np.linalg.lstsq(A, b, rcond=None)[0]
        assert np.allclose(G[m], ref)


def test_no_regularisation_recovers_an_exact_operator():
    G_true, T_in = _c(6, 8), _c(8, 20)
    ident = identify(T_in, G_true @ T_in, "none")
    assert ident.lam == 0 and np.allclose(ident.G, G_true)
    p = _c(8)
    assert estimation_error(ident.G, p, G_true @ p) < 1e-10


def test_regularisation_helps_against_noise_and_gcv_finds_it():
    # an ill-conditioned T_in and noisy data: lambda from GCV beats no regularisation
    U, _ = np.linalg.qr(_c(10, 10))
    V, _ = np.linalg.qr(_c(30, 30))
    s = np.logspace(0, -6, 10)
    T_in = (U * s) @ V[:10].conj()
    G_true = _c(4, 10) * np.logspace(0, -1, 10)
    S_out = G_true @ T_in + 1e-4 * _c(4, 30)
    p = _c(10)  # a field with components along the weak singular directions too
    none = estimation_error(identify(T_in, S_out, "none").G, p, G_true @ p)
    lam = gcv_lambda(T_in, S_out)
    gcv = estimation_error(identify(T_in, S_out, "gcv").G, p, G_true @ p)
    assert 1e-8 * s[0] < lam < s[0]
    assert gcv < 0.1 * none


def test_relative_lambda_and_bad_input():
    T_in, S_out = _c(5, 7), _c(3, 7)
    ident = identify(T_in, S_out, 1e-2)
    assert ident.lam == pytest.approx(1e-2 * np.linalg.svd(T_in, compute_uv=False)[0])
    with pytest.raises(CalibrationError, match="unknown lambda method 'lcurve'"):
        identify(T_in, S_out, "lcurve")
    with pytest.raises(CalibrationError, match="T_in has 7 sources but S_out 6"):
        identify(T_in, S_out[:, :6], "none")


def test_optimal_control_is_least_squares_and_effort_weighted():
    H, e = _c(16, 14), _c(16)
    u = optimal_control(H, e)
    assert np.allclose(u, np.linalg.lstsq(H, -e, rcond=None)[0])
    assert residual(H, e, u) < 1.0
    beta = 0.1
    u_b = optimal_control(H, e, effort=beta)
    b = beta * np.linalg.norm(H, 2) ** 2
    assert np.allclose(u_b, -np.linalg.solve(H.conj().T @ H + b * np.eye(14), H.conj().T @ e))
    assert np.linalg.norm(u_b) < np.linalg.norm(u)
    # more actuators than sensors: the exact, minimum-norm solution
    H2 = _c(6, 10)
    u2 = optimal_control(H2, e[:6])
    assert residual(H2, e[:6], u2) < 1e-10
    assert np.allclose(u2, -np.linalg.pinv(H2) @ e[:6])
