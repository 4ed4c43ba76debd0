"""Identification of the scattering filters G (paper section 2.2, docs/design.md section 5).

At each frequency, with the calibration sources as columns,

    G = argmin ||G T_in - S_out||^2 + lambda^2 ||G||^2 = S_out V diag(s / (s^2 + lambda^2)) U^H,

where T_in = U diag(s) V^H is the total pressure at the inner mics (body present)
and S_out the scattered pressure at the outer mics (present minus removed).
"""

from dataclasses import dataclass

import numpy as np

from ..errors import CalibrationError

LAMBDA_METHODS = ("none", "gcv", "loo", "discrepancy", "auto")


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


LOO_GRID = np.logspace(-8, 0, 81)  # relative lambdas that leave-one-out tries (10 a decade) ...
LOO_REFINE = 2  # ... then twice again, each time 10 times finer around the best


def loo_press(T_in, S_out, svd, lams):
    """Leave-one-source-out prediction error (Allen's PRESS) of the Tikhonov G at each absolute lambda of `lams`:
    the sum over the calibration sources i of ``||s_i - G_(i) t_i||^2``, G_(i) identified without source i, t_i and
    s_i that source's column of T_in and S_out.

    For the system T_in^T G^T = S_out^T (a source per row) the held-out residual of row i is r_i / (1 - h_ii),
    r the residual of the fit on every source and h its hat matrix W diag(f) W^H (W = conj(V), the left
    singular vectors of T_in^T; f = s^2 / (s^2 + lambda^2)): one SVD serves every fold and every lambda. The
    residual is summed from its part outside W's span and its part inside, and 1 - h_ii from the rows' norm
    outside W and sum ``(1 - f) |W_ik|^2``, so that neither loses its digits as lambda -> 0.
    """
    U, s, Vh = svd
    W = Vh.T  # S x r
    b = S_out.T  # S x M_o
    c = W.conj().T @ b  # r x M_o
    if W.shape[1] < W.shape[0]:  # more sources than inner mics: a part of each row outside W's span
        bp = b - W @ c
        outside = np.maximum(1.0 - np.sum(np.abs(W) ** 2, axis=1), 0.0)
    else:  # W square and unitary: nothing outside (its rounding would swamp the folds as lambda -> 0)
        bp, outside = np.zeros_like(b), np.zeros(W.shape[0])
    P = np.conj(bp) @ c.T  # S x r: c_k . conj(bp_i)
    C = c @ c.conj().T  # r x r
    bp2 = np.sum(np.abs(bp) ** 2, axis=1)
    lams = np.asarray(lams, float)
    g = lams[:, None] ** 2 / (s[None] ** 2 + lams[:, None] ** 2)  # (n, r): 1 - f at each lambda
    X = W[None] * g[:, None, :]  # (n, S, r): the residual inside W's span is W diag(g) c
    res2 = (bp2[None] + 2 * np.real(np.einsum("nik,ik->ni", X, P))
            + np.real(np.sum((X @ C) * np.conj(X), axis=2)))
    d = outside[None] + g @ (np.abs(W) ** 2).T  # (n, S): 1 - h_ii
    return np.sum(np.maximum(res2, 0.0) / np.maximum(d, 1e-300) ** 2, axis=1)


def pooled_loo_lambdas(T_in, S_out, svds, half):
    """:func:`loo_lambda` at every frequency of a band, each pooling the 2 `half` + 1 frequencies around it,
    with each frequency's folds computed once on LOO_GRID (not once per neighbour), then refined once around
    the pooled best. (F,) absolute lambdas."""
    F = len(svds)
    base = np.stack([loo_press(T_in[i], S_out[i], svds[i], LOO_GRID * svds[i][1][0]) for i in range(F)])
    step = LOO_GRID[1] / LOO_GRID[0]
    out = np.empty(F)
    for i in range(F):
        near = range(max(0, i - half), min(F, i + half + 1))
        best = LOO_GRID[int(np.argmin(base[list(near)].sum(axis=0)))]
        rel = best * step ** np.linspace(-1, 1, 11)
        press = sum(loo_press(T_in[j], S_out[j], svds[j], rel * svds[j][1][0]) for j in near)
        out[i] = rel[int(np.argmin(press))] * svds[i][1][0]
    return out


def loo_lambda(T_in, S_out, svd=None, neighbours=()):
    """The lambda that minimises the leave-one-source-out prediction error (:func:`loo_press`): how well G,
    identified without a source, estimates that source's scattered field from its field at the inner mics,
    which is what G must do for the primary's. `neighbours`, systems (T_in, S_out, svd) of nearby frequencies,
    pool their errors at the same lambda relative to their own s_max (a few sources' folds are few samples).
    A log grid from 1e-8 to 1 times s_max, refined twice."""
    systems = [(T_in, S_out, np.linalg.svd(T_in, full_matrices=False) if svd is None else svd), *neighbours]
    rel = LOO_GRID
    for _ in range(LOO_REFINE + 1):
        press = sum(loo_press(T, S, sv, rel * sv[1][0]) for T, S, sv in systems)
        best = rel[int(np.argmin(press))]
        rel = best * (rel[1] / rel[0]) ** np.linspace(-1, 1, 11)
    return float(best * systems[0][2][1][0])


def choose_lambda(T_in, S_out, lam, noise_norm=None, svd=None, neighbours=(), model=None):
    """Absolute lambda for a method name or a number relative to s_max (`neighbours`: see :func:`loo_lambda`;
    `model`: cross-validation's lambda, computed already).

    'discrepancy' is Morozov's principle with `noise_norm` (the lambda the measurement's noise asks for at
    least), GCV where it has no answer; 'loo' leave-one-source-out cross-validation (what the scattering's
    model, not the noise, asks for); 'auto' the larger of the two. The discrepancy principle alone regularises
    only against the noise: where the noise is far below the scattered field it leaves G free in directions
    the sources hardly excite, and G then estimates another source (the primary) badly; cross-validation
    measures exactly that. 'gcv' and 'none' as they say.
    """
    svd = np.linalg.svd(T_in, full_matrices=False) if svd is None else svd
    if isinstance(lam, str):
        if lam not in LAMBDA_METHODS:
            raise CalibrationError(f"unknown lambda method {lam!r} (known: {', '.join(LAMBDA_METHODS)}, or a number)")
        if lam == "none":
            return 0.0
        if lam == "gcv":
            return gcv_lambda(T_in, S_out, svd=svd)
        noisy = None
        if lam in ("auto", "discrepancy") and noise_norm is not None and noise_norm > 0:
            noisy = discrepancy_lambda(T_in, S_out, noise_norm, svd)
        if lam == "discrepancy":
            return noisy if noisy is not None else gcv_lambda(T_in, S_out, svd=svd)
        model = loo_lambda(T_in, S_out, svd, neighbours) if model is None else model
        return model if noisy is None else max(noisy, model)
    if lam < 0:
        raise CalibrationError(f"lambda {lam:g} must not be negative")
    return float(lam) * svd[1][0]


def lambda_rule(T_in, S_out, lam, noise_norm=None, svd=None):
    """Which rule set lambda for the method `lam`: 'discrepancy' or 'cross-validation' for 'auto' (the larger
    one), 'gcv' for 'discrepancy' without an answer, else the method's name ('given' for a number)."""
    if not isinstance(lam, str):
        return "given"
    svd = np.linalg.svd(T_in, full_matrices=False) if svd is None else svd
    noisy = (discrepancy_lambda(T_in, S_out, noise_norm, svd) if lam in ("auto", "discrepancy")
             and noise_norm is not None and noise_norm > 0 else None)
    if lam == "discrepancy":
        return "discrepancy" if noisy is not None else "gcv"
    if lam == "auto":
        return "discrepancy" if noisy is not None and noisy >= loo_lambda(T_in, S_out, svd) else "cross-validation"
    return lam


def identify_band(T_in, S_out, lam, noise_norm=None, smooth=2):
    """G at every frequency of a band, lambda chosen per frequency then smoothed across it.

    Parameters
    ----------
    T_in : ndarray (F, N_i, S)
    S_out : ndarray (F, M_o, S)
    lam : str or float
        As :func:`choose_lambda`; a data-driven choice (a method's name) is
        smoothed by a running median of log(lambda / s_max) over 2 `smooth` + 1
        frequencies (a fixed one needs no smoothing); cross-validation pools the
        same frequencies' folds.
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
    models = pooled_loo_lambdas(T_in, S_out, svds, smooth) if lam in ("auto", "loo") else [None] * F
    rel = np.array([choose_lambda(T_in[i], S_out[i], lam, None if noise_norm is None else noise_norm[i], svds[i],
                                  model=models[i]) for i in range(F)]) / s_max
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
    lam : {'none', 'gcv', 'loo', 'discrepancy', 'auto'} or float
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
