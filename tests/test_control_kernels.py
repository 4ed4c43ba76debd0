"""The controller's FELMS kernel against the plain NumPy FELMS, for any split into blocks."""

import numpy as np
import pytest

from anc_audio.control import kernels
from naive import felms as felms_reference

N_I, M_O, A, R, K, LG, LI, J = 3, 2, 2, 1, 4, 3, 5, 6


@pytest.fixture(scope="module")
def case():
    rng = np.random.default_rng(0)
    n = 10000
    t = np.arange(n)
    x = np.sin(2 * np.pi * 0.07 * t)[:, None]
    p = rng.standard_normal((n, N_I)) * 0.1 + np.sin(2 * np.pi * 0.07 * t[:, None] + rng.uniform(0, 6, N_I))
    G = rng.standard_normal((LG, M_O, N_I)) * 0.3
    H_i = rng.standard_normal((LI, M_O, A)) * 0.3
    H = rng.standard_normal((J, M_O, A)) * 0.3
    W0 = rng.standard_normal((K, A, R)) * 0.01
    return p, x, G, H_i, H, W0


def run_kernel(case, blocks, alpha=1e-3, gamma=0.9999):
    p, x, G, H_i, H, W0 = case
    W = W0.copy()
    rings = (np.zeros((LG, N_I)), np.zeros((LI, A)), np.zeros((K + J - 1, R)), np.zeros((J, M_O)))
    pos = np.full(4, -1, np.int64)
    u, e, i = np.zeros((len(p), A)), np.zeros((len(p), M_O)), 0
    f = np.zeros(A)
    for b in blocks:
        kernels.felms(p[i:i + b], x[i:i + b], G, H_i, H, W, *rings, pos, alpha, gamma, 1, u[i:i + b], e[i:i + b], f)
        i += b
    return u, e, W


def test_felms_kernel_equals_numpy(case):
    u_ref, e_ref, W_ref = felms_reference(*case, alpha=1e-3, gamma=0.9999)
    u, e, W = run_kernel(case, [len(case[0])])
    assert np.abs(u - u_ref).max() < 1e-9 and np.abs(e - e_ref).max() < 1e-9 and np.abs(W - W_ref).max() < 1e-9
    assert np.abs(W - case[5]).max() > 1e-3  # it adapted


def test_felms_kernel_is_invariant_to_the_block_split(case):
    whole = run_kernel(case, [10000])
    rng = np.random.default_rng(1)
    cuts = np.diff(np.r_[0, np.sort(rng.choice(np.arange(1, 10000), 300, replace=False)), 10000])
    for blocks in (cuts, [7] * 1428 + [4], [1] * 10000):
        split = run_kernel(case, blocks)
        for a, b in zip(whole, split):
            assert np.array_equal(a, b)
