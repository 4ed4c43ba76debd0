"""Compiled kernels of the loopback simulator (numba, explicit signatures; see docs/design.md section 7)."""

from numba import float32, float64, int64, njit, void

_OPTS = dict(nogil=True, cache=True)


@njit(void(float64[:, :], float64[:], float64[:], int64[:], float32[:, :]), **_OPTS)
def record(pressure, scale, offset, columns, out):
    """Microphones: pressure (frames x mics, Pa) times `scale` (full scale per Pa, 0 for a dead or stuck mic)
    plus `offset` (a stuck converter's value), clipped at full scale like a converter, into `columns` of
    `out`."""
    for i in range(pressure.shape[0]):
        for m in range(pressure.shape[1]):
            v = pressure[i, m] * scale[m] + offset[m]
            if v > 1.0:
                v = 1.0
            elif v < -1.0:
                v = -1.0
            out[i, columns[m]] = v
