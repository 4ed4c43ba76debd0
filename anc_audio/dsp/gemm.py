"""The product of a matrix that stays (a path matrix) with a new one every call, at the core's peak.

The FELMS multiplies its path matrices, which change only when the paths do, by each update block's windows:
(324 x 11392) times (11392 x 32) and (302 x 10368) times (10368 x 32) on paper-config1. OpenBLAS packs its
operands again at every call, which for a product of 32 columns costs about as much as the multiply-adds: one
thread ran those two products at 62 and 59 GFLOP/s where the 1024^3 product ran at 92 (float32, this project's
machine). Here the stay-put matrix A is packed once (:func:`pack`), and :func:`product` multiplies it by the
right-hand side B as it lies (rows of a flat array, any row stride) with a register tile of MR rows of A by
two vectors of B's columns: the same two products ran at 90 and 84 GFLOP/s in the same runs.

The tile (:func:`_tile`) is written in LLVM's vector types (a numba intrinsic), because numba leaves LLVM's
superword vectoriser off and a tile written as scalar loops runs scalar: MR x 2 accumulators of 32 bytes
(eight float32 or four float64), each k step two loads of B, MR broadcasts of A and 2 MR fused multiply-adds,
which keep a NaN or Inf as any product does. It suits a core with AVX2 and FMA and no wider vectors
(:func:`suits_host`); elsewhere it is correct but may be slower than BLAS, so callers ask first.

Layout of a packed A (M x K): K in blocks of ``block_k(dtype)`` (the last one shorter), each block the
ceil(M / MR) panels of MR rows (the last one zero-padded), each panel k-major: ``[k, r]`` is A[p MR + r, k0 + k].
"""

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

MR = 6  # rows of A per register tile: 6 x 2 accumulators, 2 vectors of B and a broadcast in 16 registers
VECTOR_BYTES = 32  # AVX2
PANEL_BYTES = 24576  # a panel of A (MR x block_k) stays in a 32 KiB L1 while both column tiles read it


@njit(cache=True)
def _block(itemsize):
    """The k block of the packing for elements of `itemsize` bytes: MR rows of it fill PANEL_BYTES (one
    definition for the packer and the product, which must agree)."""
    return PANEL_BYTES // (MR * itemsize)


@njit(cache=True)
def _columns(itemsize):
    """Columns of B (and C) per register tile for elements of `itemsize` bytes: two vectors."""
    return 2 * VECTOR_BYTES // itemsize


def block_k(dtype):
    """The k block of the packing for `dtype`."""
    return _block(np.dtype(dtype).itemsize)


def tile_columns(dtype):
    """Columns of B (and C) per register tile for `dtype`."""
    return _columns(np.dtype(dtype).itemsize)


def suits_host():
    """Whether this machine's cores run the tile at full width: AVX2 and FMA, and no AVX-512 (where OpenBLAS's
    own kernels are twice as wide)."""
    from llvmlite import binding

    f = binding.get_host_cpu_features()
    return bool(f.get("avx2") and f.get("fma") and not f.get("avx512f"))


def pack(A, dtype=None):
    """A (M x K) packed for :func:`product` (see the module), flat, in `dtype` (default A's)."""
    A = np.asarray(A)
    dt = np.dtype(dtype or A.dtype)
    M, K = A.shape
    panels = -(-M // MR)
    padded = np.zeros((panels * MR, K), dt)
    padded[:M] = A
    kc = block_k(dt)
    blocks = [padded[:, k0:k0 + kc].reshape(panels, MR, -1).transpose(0, 2, 1).ravel() for k0 in range(0, K, kc)]
    return np.ascontiguousarray(np.concatenate(blocks) if blocks else np.zeros(0, dt))


def scratch_size(M, N, dtype):
    """Elements of the scratch that :func:`product` needs for an M x N product."""
    nr = tile_columns(dtype)
    return -(-M // MR) * MR * (-(-N // nr) * nr)


@intrinsic
def _tile(typingctx, ap, a_off, b, b_off, ldb, c, c_off, ldc, kc, accumulate):
    """C[r, j] (+)= sum_{k < kc} Ap[k MR + r] B[k ldb + j] for r < MR and j < two vectors, Ap, B and C flat
    arrays of one float type from the offsets given, C's rows ldc apart; C is loaded first when `accumulate` is
    not 0. The accumulators live in registers through the k loop (allocas that LLVM promotes)."""
    sig = types.void(ap, a_off, b, b_off, ldb, c, c_off, ldc, kc, accumulate)

    def codegen(context, builder, signature, args):
        ap_v, a_off_v, b_v, b_off_v, ldb_v, c_v, c_off_v, ldc_v, kc_v, acc_v = args
        dt = signature.args[0].dtype
        fty = context.get_value_type(dt)
        width = VECTOR_BYTES // context.get_abi_sizeof(fty)
        vty = ir.VectorType(fty, width)
        i32, i64 = ir.IntType(32), ir.IntType(64)
        fma = cgutils.get_or_insert_function(builder.module, ir.FunctionType(vty, [vty] * 3),
                                             f"llvm.fma.v{width}f{8 * context.get_abi_sizeof(fty)}")

        def base(position, value):
            return context.make_array(signature.args[position])(context, builder, value).data

        def at(ptr, offset):
            return builder.gep(ptr, [offset if isinstance(offset, ir.Value) else ir.Constant(i64, offset)])

        def vload(ptr):
            return builder.load(builder.bitcast(ptr, vty.as_pointer()), align=4)

        def vstore(value, ptr):
            builder.store(value, builder.bitcast(ptr, vty.as_pointer()), align=4)

        A = at(base(0, ap_v), a_off_v)
        B = at(base(2, b_v), b_off_v)
        C = at(base(5, c_v), c_off_v)
        rows = [at(C, builder.mul(ir.Constant(i64, r), ldc_v)) for r in range(MR)]
        accs = [[cgutils.alloca_once(builder, vty) for _ in range(2)] for _ in range(MR)]
        with builder.if_else(builder.icmp_signed("!=", acc_v, ir.Constant(acc_v.type, 0))) as (load, zero):
            with load:
                for r in range(MR):
                    for h in range(2):
                        builder.store(vload(at(rows[r], h * width)), accs[r][h])
            with zero:
                for r in range(MR):
                    for h in range(2):
                        builder.store(ir.Constant(vty, [0.0] * width), accs[r][h])
        undef = ir.Constant(vty, ir.Undefined)
        splat = ir.Constant(ir.VectorType(i32, width), [0] * width)
        with cgutils.for_range(builder, kc_v) as loop:
            brow = at(B, builder.mul(loop.index, ldb_v))
            bv = (vload(brow), vload(at(brow, width)))
            arow = at(A, builder.mul(loop.index, ir.Constant(i64, MR)))
            for r in range(MR):
                a = builder.insert_element(undef, builder.load(at(arow, r)), ir.Constant(i32, 0))
                a = builder.shuffle_vector(a, undef, splat)
                for h in range(2):
                    builder.store(builder.call(fma, [a, bv[h], builder.load(accs[r][h])]), accs[r][h])
        for r in range(MR):
            for h in range(2):
                vstore(builder.load(accs[r][h]), at(rows[r], h * width))
        return context.get_dummy_value()

    return sig, codegen


@njit(nogil=True, cache=True)
def product(Ap, M, K, B, ldb, N, scratch, out):
    """``out[m N + j] = sum_k A[m, k] B[k ldb + j]`` for m < M, j < N: A (M x K) packed by :func:`pack`, B's K
    rows `ldb` apart in a flat array. The tiles cover N rounded up to whole tiles: they read B up to
    ``tile_columns - N`` elements past row K - 1's last (the caller leaves that much room after B) and what
    they compute there is dropped. `scratch` holds :func:`scratch_size` elements."""
    nr = _columns(Ap.itemsize)
    kc = _block(Ap.itemsize)
    panels = (M + MR - 1) // MR
    n_pad = (N + nr - 1) // nr * nr
    if K == 0:
        for q in range(M * N):
            out[q] = 0.0
        return
    offset = 0
    for k0 in range(0, K, kc):
        kb = min(kc, K - k0)
        for p in range(panels):
            for j in range(0, n_pad, nr):
                _tile(Ap, offset + p * MR * kb, B, k0 * ldb + j, ldb, scratch, p * MR * n_pad + j, n_pad, kb,
                      1 if k0 > 0 else 0)
        offset += panels * MR * kb
    for m in range(M):
        for j in range(N):
            out[m * N + j] = scratch[m * n_pad + j]
