"""The frequency-domain optimum of the control (the target FELMS converges to).

u = argmin ||e_p + H u||^2 + beta ||u||^2 = -(H^H H + beta I)^{-1} H^H e_p,
with the effort weight beta relative to the largest squared singular value of H.
"""

import numpy as np

from ..calibration.identify import filter_factors

# Effort weight (relative to s_max(H)^2) used by the study and the run's optimum: it keeps an
# ill-conditioned H (the paper's configuration 1) from asking for huge drives.
DEFAULT_EFFORT = 1e-6


def optimal_control(H, e_primary, effort=0.0):
    """Optimal actuator amplitudes.

    Parameters
    ----------
    H : ndarray (M_o, A)
        Path from the actuators to the error signals.
    e_primary : ndarray (M_o,) or (M_o, N)
        Error signals without control.
    effort : float
        Effort weighting beta relative to s_max(H)^2; it also regularises an
        ill-conditioned H (0: minimum-norm least squares).

    Returns
    -------
    ndarray (A,) or (A, N)
    """
    U, s, Vh = np.linalg.svd(H, full_matrices=False)
    filt = filter_factors(s, effort * s[0] ** 2)
    proj = U.conj().T @ e_primary
    return -(Vh.conj().T @ (filt[:, None] * proj if proj.ndim == 2 else filt * proj))


def residual(H, e_primary, u):
    """Control error ||e_p + H u|| / ||e_p||."""
    return float(np.linalg.norm(e_primary + H @ u) / np.linalg.norm(e_primary))
