"""Identification of the scattering filters G (paper section 2.2, DESIGN.md section 7).

At each frequency, with the calibration sources as columns,

    G = argmin ||G T_in - S_out||^2 + lambda^2 ||G||^2 = S_out V diag(s / (s^2 + lambda^2)) U^H,

where T_in = U diag(s) V^H is the total pressure at the inner mics (body present)
and S_out the scattered pressure at the outer mics (present minus removed).
"""

from dataclasses import dataclass

import numpy as np

from ..errors import CalibrationError

LAMBDA_METHODS = ("none", "gcv")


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


def tikhonov(T_in, S_out, lam, svd=None):
    """Tikhonov-regularised G from the SVD of T_in (N_i x S) and S_out (M_o x S); `lam` absolute.

    `svd`, if given, is ``np.linalg.svd(T_in, full_matrices=False)``, computed once by the caller.
    """
    U, s, Vh = np.linalg.svd(T_in, full_matrices=False) if svd is None else svd
    filt = s / (s**2 + lam**2) if lam > 0 else np.where(s > s[0] * 1e-14, 1.0 / np.where(s > 0, s, 1.0), 0.0)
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


def identify(T_in, S_out, lam="gcv"):
    """G with lambda given as a method name or as a number relative to the largest singular value.

    Parameters
    ----------
    T_in : ndarray (N_i, S)
    S_out : ndarray (M_o, S)
    lam : {'none', 'gcv'} or float
    """
    if T_in.shape[1] != S_out.shape[1]:
        raise CalibrationError(f"T_in has {T_in.shape[1]} sources but S_out {S_out.shape[1]}")
    svd = np.linalg.svd(T_in, full_matrices=False)
    if isinstance(lam, str):
        if lam not in LAMBDA_METHODS:
            raise CalibrationError(f"unknown lambda method {lam!r} (known: {', '.join(LAMBDA_METHODS)}, or a number)")
        value = 0.0 if lam == "none" else gcv_lambda(T_in, S_out, svd=svd)
    else:
        if lam < 0:
            raise CalibrationError(f"lambda {lam:g} must not be negative")
        value = float(lam) * svd[1][0]
    return tikhonov(T_in, S_out, value, svd=svd)


def estimation_error(G, p_inner, s_outer):
    """||G p - s|| / ||s||: how well G estimates a scattered field it was not identified from."""
    return float(np.linalg.norm(G @ p_inner - s_outer) / np.linalg.norm(s_outer))
