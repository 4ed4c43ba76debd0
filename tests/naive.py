"""Plain NumPy versions of the compiled kernels: what they must compute, written the obvious way."""

import numpy as np


def decimate(x, h, factor):
    """Filter every column of `x` with `h` (zero initial state) and keep samples 0, factor, 2 factor, ..."""
    y = np.stack([np.convolve(x[:, c].astype(float), h)[: len(x)] for c in range(x.shape[1])], axis=1)
    return y[::factor]


def interpolate(z, g, factor):
    """Insert factor - 1 zeros after every sample of `z`, filter with `factor` * g (zero initial state)."""
    up = np.zeros((len(z) * factor, z.shape[1]))
    up[::factor] = z
    return np.stack([np.convolve(up[:, c], factor * g)[: len(up)] for c in range(z.shape[1])], axis=1)
