"""The product of a matrix that stays (a path matrix) with a new one every call, at the core's peak, for any number
of columns.

The FELMS multiplies its path matrices, which change only when the paths do, by each call's windows: (324 x
11392) times (11392 x N) and (302 x 10368) times (10368 x N) on paper-config1, N the control samples of a call or
of an update block (6 or 7 at 256-frame blocks, 32 at 1280). OpenBLAS packs its operands again at every call,
which for a product of few columns costs about as much as the multiply-adds: one thread ran those two products
at 62 and 59 GFLOP/s where the 1024^3 product ran at 92 (float32, 32 columns, an AVX2 machine), and at 14 GFLOP/s
with 6 columns (an AVX-512 one). Here the stay-put matrix A is packed once (:func:`pack`), and :func:`product`
multiplies it by the right-hand side B as it lies (rows of a flat array, any row stride).

The register tile (:func:`_tile`) holds two vectors of a panel's rows of A by up to NC columns of B: each k step
two loads of A, a broadcast of each column's B and 2 NC fused multiply-adds into 2 NC accumulators (which keep a
NaN or Inf as any product does). With the rows in the vector lanes, a product of one column runs at the speed
memory streams A, and one of 6 at the tile's full rate; wider products take the columns 6 at a time, with the
panel of A in L1 while they do. It is written in LLVM's vector types (a numba intrinsic), because numba leaves
LLVM's superword vectoriser off and a tile written as scalar loops runs scalar; the vectors are the host's
widest (32 bytes with AVX2, 64 with AVX-512), so the packing depends on the host, as a compiled kernel does.

Layout of a packed A (M x K): K in blocks of ``block_k(dtype)`` (the last one shorter), each block the
ceil(M / MR) panels of MR = two vectors' rows (the last one zero-padded), each panel k-major: ``[k, r]`` is
A[p MR + r, k0 + k].
"""

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic


def _host_vector_bytes():
    """The host's widest float vectors: 64 bytes with AVX-512, else 32 (AVX2; on a core without it LLVM splits
    them, correct and slower)."""
    from llvmlite import binding

    return 64 if binding.get_host_cpu_features().get("avx512f") else 32


VECTOR_BYTES = _host_vector_bytes()
# columns of B per register tile: 2 NC accumulators, 2 vectors of A and a broadcast in the 16 vector registers of
# AVX2 (NC 6) or the 32 of AVX-512 (NC 12)
NC = 6 if VECTOR_BYTES == 32 else 12
PANEL_BYTES = 24576  # a panel of A (MR x block_k) stays in L1 (32 KiB at least) while the column tiles read it


@njit(cache=True)
def _rows(itemsize):
    """Rows of A per panel (two vectors) for elements of `itemsize` bytes."""
    return 2 * VECTOR_BYTES // itemsize


@njit(cache=True)
def _block(itemsize):
    """The k block of the packing for elements of `itemsize` bytes: a panel of it fills PANEL_BYTES (one
    definition for the packer and the product, which must agree)."""
    return PANEL_BYTES // (_rows(itemsize) * itemsize)


def panel_rows(dtype):
    """MR, the rows of A per panel for `dtype`."""
    return _rows(np.dtype(dtype).itemsize)


def block_k(dtype):
    """The k block of the packing for `dtype`."""
    return _block(np.dtype(dtype).itemsize)


def suits_host():
    """Whether this machine's cores have the tile's instructions at full speed: AVX2 and FMA (or AVX-512)."""
    from llvmlite import binding

    f = binding.get_host_cpu_features()
    return bool(f.get("avx2") and f.get("fma"))


def pack(A, dtype=None):
    """A (M x K) packed for :func:`product` (see the module), flat, in `dtype` (default A's)."""
    A = np.asarray(A)
    dt = np.dtype(dtype or A.dtype)
    M, K = A.shape
    mr = panel_rows(dt)
    panels = -(-M // mr)
    padded = np.zeros((panels * mr, K), dt)
    padded[:M] = A
    kc = block_k(dt)
    blocks = [padded[:, k0:k0 + kc].reshape(panels, mr, -1).transpose(0, 2, 1).ravel() for k0 in range(0, K, kc)]
    return np.ascontiguousarray(np.concatenate(blocks) if blocks else np.zeros(0, dt))


def scratch_size(M, N, dtype):
    """Elements of the scratch that :func:`product` needs for an M x N product."""
    mr = panel_rows(dtype)
    return -(-M // mr) * mr * N


@intrinsic
def _tile(typingctx, nc, ap, a_off, b, b_off, ldb, c, c_off, ldc, kc, accumulate):
    """C[j ldc + r] (+)= sum_{k < kc} Ap[k MR + r] B[k ldb + j] for r < MR (two vectors of a panel's rows) and
    j < `nc` (1 to NC), Ap, B and C flat arrays of one float type from the offsets given, C's columns ldc apart;
    C is loaded first when `accumulate` is not 0. A tile is generated for each column count and `nc` picks one
    (the accumulators must be registers, so their number is the code's, not a loop's). The accumulators live in
    registers through the k loop (allocas that LLVM promotes)."""
    sig = types.void(nc, ap, a_off, b, b_off, ldb, c, c_off, ldc, kc, accumulate)

    def codegen(context, builder, signature, args):
        nc_v, ap_v, a_off_v, b_v, b_off_v, ldb_v, c_v, c_off_v, ldc_v, kc_v, acc_v = args
        fty = context.get_value_type(signature.args[1].dtype)
        size = context.get_abi_sizeof(fty)
        width = VECTOR_BYTES // size
        vty = ir.VectorType(fty, width)
        i32, i64 = ir.IntType(32), ir.IntType(64)
        fma = cgutils.get_or_insert_function(builder.module, ir.FunctionType(vty, [vty] * 3),
                                             f"llvm.fma.v{width}f{8 * size}")

        def base(position, value):
            return context.make_array(signature.args[position])(context, builder, value).data

        def at(ptr, offset):
            return builder.gep(ptr, [offset if isinstance(offset, ir.Value) else ir.Constant(i64, offset)])

        def vload(ptr):
            return builder.load(builder.bitcast(ptr, vty.as_pointer()), align=size)

        def vstore(value, ptr):
            builder.store(value, builder.bitcast(ptr, vty.as_pointer()), align=size)

        A = at(base(1, ap_v), a_off_v)
        B = at(base(3, b_v), b_off_v)
        C = at(base(6, c_v), c_off_v)
        accs = [[cgutils.alloca_once(builder, vty) for _ in range(2)] for _ in range(NC)]
        undef = ir.Constant(vty, ir.Undefined)
        splat = ir.Constant(ir.VectorType(i32, width), [0] * width)

        def columns(n):  # the tile of n columns
            cols = [at(C, builder.mul(ir.Constant(i64, j), ldc_v)) for j in range(n)]
            with builder.if_else(builder.icmp_signed("!=", acc_v, ir.Constant(acc_v.type, 0))) as (load, zero):
                with load:
                    for j in range(n):
                        for h in range(2):
                            builder.store(vload(at(cols[j], h * width)), accs[j][h])
                with zero:
                    for j in range(n):
                        for h in range(2):
                            builder.store(ir.Constant(vty, [0.0] * width), accs[j][h])
            with cgutils.for_range(builder, kc_v) as loop:
                arow = at(A, builder.mul(loop.index, ir.Constant(i64, 2 * width)))
                av = (vload(arow), vload(at(arow, width)))
                brow = at(B, builder.mul(loop.index, ldb_v))
                for j in range(n):
                    bj = builder.insert_element(undef, builder.load(at(brow, j)), ir.Constant(i32, 0))
                    bj = builder.shuffle_vector(bj, undef, splat)
                    for h in range(2):
                        builder.store(builder.call(fma, [av[h], bj, builder.load(accs[j][h])]), accs[j][h])
            for j in range(n):
                for h in range(2):
                    vstore(builder.load(accs[j][h]), at(cols[j], h * width))

        for n in range(1, NC + 1):
            with builder.if_then(builder.icmp_signed("==", nc_v, ir.Constant(nc_v.type, n))):
                columns(n)
        return context.get_dummy_value()

    return sig, codegen


@njit(nogil=True, cache=True)
def product(Ap, M, K, B, ldb, N, scratch, out):
    """``out[m N + j] = sum_k A[m, k] B[k ldb + j]`` for m < M, j < N: A (M x K) packed by :func:`pack`, B's K
    rows `ldb` apart in a flat array (read only where the product needs it). `scratch` holds
    :func:`scratch_size` elements (C by columns, a panel's rows contiguous)."""
    mr = _rows(Ap.itemsize)
    kc = _block(Ap.itemsize)
    panels = (M + mr - 1) // mr
    ldc = panels * mr
    if K == 0:
        for q in range(M * N):
            out[q] = 0.0
        return
    groups = (N + NC - 1) // NC  # the columns in groups as even as can be (no tile of one column beside six)
    offset = 0
    for k0 in range(0, K, kc):
        kb = min(kc, K - k0)
        for p in range(panels):
            j = 0
            for g in range(groups):
                nc = (N - j) // (groups - g)
                _tile(nc, Ap, offset + p * mr * kb, B, k0 * ldb + j, ldb, scratch, j * ldc + p * mr, ldc, kb,
                      1 if k0 > 0 else 0)
                j += nc
        offset += panels * mr * kb
    for m in range(M):
        for j in range(N):
            out[m * N + j] = scratch[j * ldc + m]
