"""Tikhonov identification of G and the optimal control, against plain NumPy references."""

import numpy as np
import pytest

from anc_audio.calibration.identify import (choose_lambda, discrepancy_lambda, estimation_error, gcv_lambda, identify,
                                            lambda_rule, loo_lambda, loo_press, tikhonov)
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


@pytest.mark.parametrize("n_i, sources, outer", [(24, 12, 12), (8, 14, 5), (10, 10, 3)])
def test_leave_one_out_is_the_error_of_every_refit_without_a_source(n_i, sources, outer):
    """PRESS from one SVD against G identified again without each source in turn, predicting that source: more
    inner mics than sources (no part outside the span), fewer, as many; a weak source; lambda from 1e-9 s_max
    (where the folds' residuals and 1 - h_ii both vanish) to s_max."""
    T_in, S_out = _c(n_i, sources), _c(outer, sources)
    T_in[:, 0] *= 1e-3
    svd = np.linalg.svd(T_in, full_matrices=False)
    lams = svd[1][0] * np.array([1e-9, 1e-6, 1e-3, 0.05, 0.3, 1.0])
    refits = [sum(np.sum(np.abs(S_out[:, i] - tikhonov(np.delete(T_in, i, 1), np.delete(S_out, i, 1), lam).G
                                @ T_in[:, i]) ** 2) for i in range(sources)) for lam in lams]
    assert np.allclose(loo_press(T_in, S_out, svd, lams), refits, rtol=1e-9, atol=0)
    best = loo_lambda(T_in, S_out, svd)
    grid = svd[1][0] * np.logspace(-8, 0, 400)
    assert loo_press(T_in, S_out, svd, [best])[0] <= loo_press(T_in, S_out, svd, grid).min() * (1 + 1e-6)


def test_lambda_auto_is_the_larger_of_the_noise_and_the_models():
    """The discrepancy principle asks for at least the lambda the noise needs; leave-one-out for what the
    scattering's model needs: auto takes the larger, says which, and without a noise level is leave-one-out."""
    G_true, T_in = _c(6, 10), _c(10, 8)
    S_out = G_true @ T_in + 1e-3 * _c(6, 8)
    s_max = np.linalg.svd(T_in, compute_uv=False)[0]
    model = loo_lambda(T_in, S_out)
    for noise in (1e-4, 1.0, 5.0):  # far under the model's error, about it, far over it
        noisy = discrepancy_lambda(T_in, S_out, noise)
        auto = choose_lambda(T_in, S_out, "auto", noise)
        expected = model if noisy is None else max(noisy, model)
        assert auto == pytest.approx(expected)
        assert lambda_rule(T_in, S_out, "auto", noise) == ("discrepancy" if noisy is not None and noisy >= model
                                                          else "cross-validation")
    assert choose_lambda(T_in, S_out, "auto") == pytest.approx(model)
    assert choose_lambda(T_in, S_out, "loo") == pytest.approx(model)
    assert choose_lambda(T_in, S_out, "discrepancy", 1.0) == pytest.approx(discrepancy_lambda(T_in, S_out, 1.0))
    assert choose_lambda(T_in, S_out, "discrepancy") == pytest.approx(gcv_lambda(T_in, S_out))
    assert 0 < model < s_max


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
