"""Identification of the scattering filters G (paper section 2.2, docs/design.md section 5).

At each frequency, with the calibration sources as columns,

    G = argmin ||G T_in - S_out||^2 + lambda^2 ||G||^2 = S_out V diag(s / (s^2 + lambda^2)) U^H,

where T_in = U diag(s) V^H is the total pressure at the inner mics (body present)
and S_out the scattered pressure at the outer mics (present minus removed).
"""

from dataclasses import dataclass

import numpy as np

from ..errors import CalibrationError

LAMBDA_METHODS = ("none", "gcv", "auto")


@dataclass
class Identified:
    """G at one frequency and how it was obtained."""

    G: np.ndarray  # M_o x N_i
    lam: float  # absolute lambda used
    singular_values: np.ndarray

    @property
    def condition(self):
        """Condition number of T_in."""
        s = self.singular_values
        return float(s[0] / s[-1]) if s[-1] > 0 else np.inf


PINV_CUTOFF = 1e-12  # an unregularised inverse leaves out the singular values below this times the largest


def filter_factors(s, lam2):
    """The Tikhonov filter of the singular values `s` (largest first): s / (s^2 + lam2), or for lam2 = 0 the
    pseudo-inverse's 1 / s, without the values below PINV_CUTOFF times the largest."""
    if lam2 > 0:
        return s / (s**2 + lam2)
    return np.where(s > s[0] * PINV_CUTOFF, 1.0 / np.where(s > 0, s, 1.0), 0.0)


def tikhonov(T_in, S_out, lam, svd=None):
    """Tikhonov-regularised G from the SVD of T_in (N_i x S) and S_out (M_o x S); `lam` absolute.

    `svd`, if given, is ``np.linalg.svd(T_in, full_matrices=False)``, computed once by the caller.
    """
    U, s, Vh = np.linalg.svd(T_in, full_matrices=False) if svd is None else svd
    filt = filter_factors(s, lam**2)
    return Identified(G=(S_out @ Vh.conj().T * filt) @ U.conj().T, lam=float(lam), singular_values=s)


def gcv_lambda(T_in, S_out, n_grid=200, svd=None):
    """Lambda minimising generalised cross-validation over a log grid from 1e-8 to 1 times s_max.

    The system solved is T_in^T G^T = S_out^T: each outer mic is one right-hand side.
    """
    U, s, Vh = np.linalg.svd(T_in, full_matrices=False) if svd is None else svd
    A = T_in.T  # S x N_i, its SVD is conj(V) s U^T
    b = S_out.T  # S x M_o
    Ub = (Vh.conj() @ b)  # components of b on the left singular vectors of A
    rest = np.sum(np.abs(b) ** 2) - np.sum(np.abs(Ub) ** 2)
    m = A.shape[0]
    best, best_lam = np.inf, 0.0
    for lam in s[0] * np.logspace(-8, 0, n_grid):
        f = s**2 / (s**2 + lam**2)
        resid = np.sum(np.abs((1 - f)[:, None] * Ub) ** 2) + max(rest, 0.0)
        denom = (m - np.sum(f)) ** 2
        if denom <= 0:
            continue
        g = resid / denom
        if g < best:
            best, best_lam = g, lam
    return best_lam


def residual_norm(S_out, svd, lam):
    """||G_lambda T_in - S_out||_F from the SVD of T_in, without forming G."""
    U, s, Vh = svd
    f = s**2 / (s**2 + lam**2) if lam > 0 else (s > s[0] * 1e-14).astype(float)
    SV = S_out @ Vh.conj().T  # components of S on the right singular vectors
    outside = np.sum(np.abs(S_out) ** 2) - np.sum(np.abs(SV) ** 2)
    return float(np.sqrt(max(outside, 0.0) + np.sum(np.abs(SV * (1 - f)) ** 2)))


def discrepancy_lambda(T_in, S_out, noise_norm, svd=None):
    """Morozov's discrepancy principle: the lambda whose residual equals the noise, or None.

    `noise_norm` is the expected Frobenius norm of the noise in S_out (from the
    measured noise floor). None when even lambda = s_max leaves a residual
    below the noise, or lambda -> 0 one above it (then GCV decides).
    """
    svd = np.linalg.svd(T_in, full_matrices=False) if svd is None else svd
    s_max = svd[1][0]
    lo, hi = np.log(1e-8 * s_max), np.log(s_max)
    if not residual_norm(S_out, svd, np.exp(lo)) < noise_norm < residual_norm(S_out, svd, np.exp(hi)):
        return None
    for _ in range(60):  # the residual grows with lambda: bisect in log lambda
        mid = 0.5 * (lo + hi)
        if residual_norm(S_out, svd, np.exp(mid)) < noise_norm:
            lo = mid
        else:
            hi = mid
    return float(np.exp(0.5 * (lo + hi)))


def choose_lambda(T_in, S_out, lam, noise_norm=None, svd=None):
    """Absolute lambda for a method name ('none', 'gcv', 'auto') or a number relative to s_max.

    'auto' is the discrepancy principle with `noise_norm`, GCV where it has no answer.
    """
    svd = np.linalg.svd(T_in, full_matrices=False) if svd is None else svd
    if isinstance(lam, str):
        if lam not in LAMBDA_METHODS:
            raise CalibrationError(f"unknown lambda method {lam!r} (known: {', '.join(LAMBDA_METHODS)}, or a number)")
        if lam == "none":
            return 0.0
        if lam == "auto" and noise_norm is not None and noise_norm > 0:
            value = discrepancy_lambda(T_in, S_out, noise_norm, svd)
            if value is not None:
                return value
        return gcv_lambda(T_in, S_out, svd=svd)
    if lam < 0:
        raise CalibrationError(f"lambda {lam:g} must not be negative")
    return float(lam) * svd[1][0]


def identify_band(T_in, S_out, lam, noise_norm=None, smooth=2):
    """G at every frequency of a band, lambda chosen per frequency then smoothed across it.

    Parameters
    ----------
    T_in : ndarray (F, N_i, S)
    S_out : ndarray (F, M_o, S)
    lam : str or float
        As :func:`choose_lambda`; a data-driven choice ('auto', 'gcv') is
        smoothed by a running median of log(lambda / s_max) over 2 `smooth` + 1
        frequencies (a fixed one needs no smoothing).
    noise_norm : ndarray (F,), optional
        Expected norm of the noise in S_out at each frequency.

    Returns
    -------
    G : ndarray (F, M_o, N_i)
    lam_abs, lam_rel : ndarray (F,)
    condition : ndarray (F,)
    """
    F = T_in.shape[0]
    svds = [np.linalg.svd(T_in[i], full_matrices=False) for i in range(F)]
    s_max = np.array([sv[1][0] for sv in svds])
    rel = np.array([choose_lambda(T_in[i], S_out[i], lam, None if noise_norm is None else noise_norm[i], svds[i])
                    for i in range(F)]) / s_max
    if isinstance(lam, str) and lam != "none" and F > 1:
        logs = np.log(np.maximum(rel, 1e-300))
        rel = np.exp([np.median(logs[max(0, i - smooth):i + smooth + 1]) for i in range(F)])
    G = np.stack([tikhonov(T_in[i], S_out[i], rel[i] * s_max[i], svd=svds[i]).G for i in range(F)])
    cond = np.array([sv[1][0] / sv[1][-1] if sv[1][-1] > 0 else np.inf for sv in svds])
    return G, rel * s_max, rel, cond


def identify(T_in, S_out, lam="gcv", noise_norm=None):
    """G with lambda given as a method name or as a number relative to the largest singular value.

    Parameters
    ----------
    T_in : ndarray (N_i, S)
    S_out : ndarray (M_o, S)
    lam : {'none', 'gcv', 'auto'} or float
    noise_norm : float, optional
        For 'auto': the expected norm of the noise in S_out.
    """
    if T_in.shape[1] != S_out.shape[1]:
        raise CalibrationError(f"T_in has {T_in.shape[1]} sources but S_out {S_out.shape[1]}")
    svd = np.linalg.svd(T_in, full_matrices=False)
    return tikhonov(T_in, S_out, choose_lambda(T_in, S_out, lam, noise_norm, svd), svd=svd)


def estimation_error(G, p_inner, s_outer):
    """||G p - s|| / ||s||: how well G estimates a scattered field it was not identified from."""
    return float(np.linalg.norm(G @ p_inner - s_outer) / np.linalg.norm(s_outer))
