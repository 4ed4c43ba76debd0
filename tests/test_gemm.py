"""The packed matrix product (anc_audio.dsp.gemm) against NumPy's."""

import numpy as np
import pytest

from anc_audio.dsp import gemm


def run(A, B, ldb=None, pad=np.nan):
    """gemm.product of A and B, B's rows `ldb` apart in a flat array with 16 of `pad` after it."""
    M, K = A.shape
    N = B.shape[1]
    ldb = ldb or N
    dt = A.dtype
    flat = np.full(K * ldb + 16, pad, dt)
    flat[:K * ldb].reshape(K, ldb)[:, :N] = B
    out = np.full(M * N + 5, 7.0, dt)  # past M N: nothing written
    scratch = np.full(gemm.scratch_size(M, N, dt), np.nan, dt)
    gemm.product(gemm.pack(A), M, K, flat, ldb, N, scratch, out)
    assert np.all(out[M * N:] == 7.0)
    return out[:M * N].reshape(M, N)


@pytest.mark.parametrize("dtype, tol", [(np.float64, 1e-13), (np.float32, 2e-5)])
@pytest.mark.parametrize("M, K, N, ldb", [(1, 1, 1, None), (7, 5, 3, None), (6, 1025, 16, None), (13, 2000, 17, 23),
                                          (5, 3000, 40, None), (50, 4100, 8, 9), (70, 900, 6, None), (33, 400, 7, 7),
                                          (40, 300, 13, None), (3, 200, 25, 30), (16, 700, 12, None),
                                          (48, 500, 9, None), (8, 300, 5, None)])
def test_the_packed_product_equals_numpy(dtype, tol, M, K, N, ldb):
    """Rows of A not a whole number of panels, K across several k blocks and not a whole one, N of one column to
    several tiles' worth and not a whole number of them, B's rows further apart than N: NaN beyond B's columns
    is never read."""
    rng = np.random.default_rng(M * K + N)
    A, B = rng.standard_normal((M, K)).astype(dtype), rng.standard_normal((K, N)).astype(dtype)
    ref = A.astype(float) @ B.astype(float)
    assert np.abs(run(A, B, ldb) - ref).max() <= tol * np.abs(ref).max()


def test_the_packed_layout_is_k_blocks_of_panels_of_mr_rows():
    mr, kc = gemm.panel_rows(np.float32), gemm.block_k(np.float32)
    assert mr * kc * 4 == gemm.PANEL_BYTES and mr in (16, 32)  # two vectors of AVX2 or AVX-512
    M, K = mr + 2, kc + 3
    A = np.arange(M * K, dtype=np.float32).reshape(M, K)
    Ap = gemm.pack(A)
    tail = mr // 2  # the 2 rows left over fit in half a panel (one vector)
    assert Ap.size == (mr + tail) * K and gemm.packed_rows(M, np.float32) == mr + tail
    assert Ap[1] == A[1, 0] and Ap[mr] == A[0, 1]  # panel 0, k 0: rows 0 .. MR-1; then k 1
    assert Ap[mr * kc] == A[mr, 0] and Ap[mr * kc + 1] == A[mr + 1, 0] and Ap[mr * kc + 2] == 0.0  # the tail
    assert Ap[mr * kc + tail] == A[mr, 1]  # the tail's k 1
    assert Ap[(mr + tail) * kc] == A[0, kc]  # the second k block
    assert gemm.packed_rows(mr + tail + 1, np.float32) == 2 * mr  # more than half a panel left: a whole one
    assert gemm.packed_rows(2 * mr, np.float32) == 2 * mr


def test_a_nan_or_inf_in_the_operands_reaches_only_its_outputs():
    """The fused multiply-adds keep NaN and Inf as a product does (the FELMS's watchdog looks for them)."""
    A, B = np.ones((6, 10)), np.ones((10, 16))
    B[3, 5], B[4, 7] = np.nan, np.inf
    A[2, 1] = np.nan
    C = run(A, B, pad=0.0)
    assert np.isnan(C[:, 5]).all() and np.isinf(C[[0, 1, 3, 4, 5], 7]).all() and np.isnan(C[2]).all()
    others = np.delete(np.delete(C, 2, axis=0), [5, 7], axis=1)
    assert np.all(others == 10.0)


def test_the_felms_packs_its_paths_where_the_core_suits_the_tile(monkeypatch):
    from anc_audio.control.felms import Felms

    rng = np.random.default_rng(0)
    G, H_i, H = (rng.standard_normal((3, 2, n)) for n in (3, 2, 2))

    def felms(update, rows, suits=True, **kw):
        monkeypatch.setattr(gemm, "suits_host", lambda: suits)
        return Felms(G, H_i, H, 4, update=update, max_rows=rows, **kw)

    for update, rows in ((1, 1), (4, 7), (32, 64)):  # any samples per call: the windows are then columns
        assert felms(update, rows).packed and felms(update, rows).across
    assert not felms(32, 64, suits=False).packed and felms(32, 64, suits=False).across
    assert not felms(32, 8, suits=False).across  # BLAS: few samples per product run faster as rows
    assert not felms(32, 64, packed=False).packed


@pytest.mark.parametrize("dtype, tol", [(np.float64, 1e-13), (np.float32, 2e-5)])
@pytest.mark.parametrize("M, C, L, N, start", [(1, 1, 1, 1, 0), (16, 32, 32, 32, 40), (20, 10, 37, 7, 3),
                                               (33, 9, 200, 13, 5), (5, 3, 500, 25, 1)])
def test_the_windows_product_equals_numpy_on_the_copied_windows(dtype, tol, M, C, L, N, start):
    """A (M x C L) times the N windows of L samples of a channel-major history read where they lie: windows
    that cross the packing's k blocks mid-channel, channels longer than a k block; samples outside the windows
    (NaN) are never read."""
    rng = np.random.default_rng(M + C * L + N)
    A = rng.standard_normal((M, C * L)).astype(dtype)
    hist = np.full((C, start + L + N + 3), np.nan, dtype)
    hist[:, start:start + L + N - 1] = rng.standard_normal((C, L + N - 1))
    T = np.stack([hist[:, start + j:start + j + L].ravel() for j in range(N)], axis=1)  # C L x N
    ref = A.astype(float) @ T.astype(float)
    out = np.full(M * N + 5, 7.0, dtype)
    scratch = np.full(gemm.scratch_size(M, N, dtype), np.nan, dtype)
    gemm.windows_product(gemm.pack(A), M, hist, start, L, N, scratch, out)
    assert np.all(out[M * N:] == 7.0)
    assert np.abs(out[:M * N].reshape(M, N) - ref).max() <= tol * np.abs(ref).max()


@pytest.mark.parametrize("columns, count, step", [(1, 1, 1), (5, 9, 3), (40, 4, 16), (70, 7, 40)])
def test_the_weighted_windows_equal_numpy(columns, count, step):
    """The windows of a polyphase FIR's outputs, several per tile (their taps read `step` back per tile column,
    zero where a window does not reach), any number of them; the columns a panel of lanes or not."""
    dt = np.float32
    rng = np.random.default_rng(columns + count)
    taps = 23
    h = rng.standard_normal(taps).astype(dt)
    G = (gemm.WINDOWS_NC - 1) * step
    w = np.concatenate([np.zeros(G, dt), h, np.zeros(G, dt)])
    rows = 2 + (count - 1) * step + taps
    X = np.zeros((rows + 1, columns), dt)  # a row more: the last panel reads past the last column
    X[:rows] = rng.standard_normal((rows, columns))
    P = gemm.padded(columns, dt)
    out = np.full(count * P + 3, 7.0, dt)
    gemm.weighted_windows(X[:rows], 2, step, count, w, taps, out)
    ref = np.stack([h.astype(float) @ X[2 + m * step:2 + m * step + taps].astype(float) for m in range(count)])
    assert np.abs(out[:count * P].reshape(count, P)[:, :columns] - ref).max() <= 2e-5 * np.abs(ref).max()
    assert np.all(out[count * P:] == 7.0)
