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

The same tile serves products whose right-hand side is not stored as a matrix: :func:`windows_product` reads the
windows of a channel-major history where they lie (B's rows in segments, a channel each: the FELMS's Toeplitz
matrices, which it copied before, 20 of paper-config3's 40 us per call of 32 samples), and
:func:`weighted_windows` (a polyphase decimator's outputs) takes the rows of a signal as A, its channels in the
lanes, and the FIR's taps as B, a few windows at once.

Layout of a packed A (M x K): K in blocks of ``block_k(dtype)`` (the last one shorter), each block the
M // MR panels of MR = two vectors' rows, then a tail panel of the rows left over: half a panel (one vector) where
they fit in it, else a whole one, zero-padded (:func:`packed_rows`; a matrix of 16 rows on AVX-512's float32
panels of 32 then does no work on padding); each panel k-major: ``[k, r]`` is A[p MR + r, k0 + k].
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


@njit(cache=True)
def _tail(M, mr):
    """Rows of the last panel of an M-row packing: none, half a panel (one vector) where the rows left over fit in
    it, else a whole one (zero-padded)."""
    rest = M % mr
    return 0 if rest == 0 else (mr // 2 if rest <= mr // 2 else mr)


def packed_rows(M, dtype):
    """The rows of an M-row packing for `dtype`: whole panels of MR, then the tail (:func:`_tail`)."""
    mr = panel_rows(dtype)
    return M // mr * mr + int(_tail(M, mr))


def pack(A, dtype=None):
    """A (M x K) packed for :func:`product` (see the module), flat, in `dtype` (default A's)."""
    A = np.asarray(A)
    dt = np.dtype(dtype or A.dtype)
    M, K = A.shape
    mr = panel_rows(dt)
    full, rows = M // mr, packed_rows(M, dt)
    padded = np.zeros((rows, K), dt)
    padded[:M] = A
    kc = block_k(dt)
    blocks = []
    for k0 in range(0, K, kc):
        part = padded[:, k0:k0 + kc]
        blocks.append(part[:full * mr].reshape(full, mr, part.shape[1]).transpose(0, 2, 1).ravel())
        blocks.append(part[full * mr:].T.ravel())  # the tail panel, k-major
    return np.ascontiguousarray(np.concatenate(blocks) if blocks else np.zeros(0, dt))


def scratch_size(M, N, dtype):
    """Elements of the scratch that :func:`product` needs for an M x N product."""
    return packed_rows(M, dtype) * N


@intrinsic
def _tile(typingctx, nc, vectors, ap, a_off, lda, b, b_off, ldb, ldj, first, seg, jump, c, c_off, ldc, kc,
          accumulate):
    """C[j ldc + r] (+)= sum_{k < kc} Ap[k lda + r] B[b_k + j ldj] for r < `vectors` (1 or 2) vectors' rows and
    j < `nc` (1 to NC), Ap, B and C flat arrays of one float type from the offsets given, C's columns ldc apart;
    B's rows lie in segments: b_k steps by `ldb` from `b_off`, and by `jump` more after the `first` rows and then
    after every `seg` rows (the windows of a channel-major history: a segment per channel). C is loaded first when
    `accumulate` is not 0. A tile is generated for each column and vector count, and (`nc`, `vectors`) pick one
    (the accumulators must be registers, so their number is the code's, not a loop's). The accumulators live in
    registers through the k loop (allocas that LLVM promotes)."""
    sig = types.void(nc, vectors, ap, a_off, lda, b, b_off, ldb, ldj, first, seg, jump, c, c_off, ldc, kc, accumulate)

    def codegen(context, builder, signature, args):
        (nc_v, vec_v, ap_v, a_off_v, lda_v, b_v, b_off_v, ldb_v, ldj_v, first_v, seg_v, jump_v, c_v, c_off_v, ldc_v,
         kc_v, acc_v) = args
        fty = context.get_value_type(signature.args[2].dtype)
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

        A = at(base(2, ap_v), a_off_v)
        B = at(base(5, b_v), b_off_v)
        C = at(base(12, c_v), c_off_v)
        accs = [[cgutils.alloca_once(builder, vty) for _ in range(2)] for _ in range(NC)]
        boff, left = cgutils.alloca_once(builder, i64), cgutils.alloca_once(builder, i64)  # B's row; its segment's
        undef = ir.Constant(vty, ir.Undefined)
        splat = ir.Constant(ir.VectorType(i32, width), [0] * width)

        def columns(n, v):  # the tile of n columns by v vectors of rows
            cols = [at(C, builder.mul(ir.Constant(i64, j), ldc_v)) for j in range(n)]
            with builder.if_else(builder.icmp_signed("!=", acc_v, ir.Constant(acc_v.type, 0))) as (load, zero):
                with load:
                    for j in range(n):
                        for h in range(v):
                            builder.store(vload(at(cols[j], h * width)), accs[j][h])
                with zero:
                    for j in range(n):
                        for h in range(v):
                            builder.store(ir.Constant(vty, [0.0] * width), accs[j][h])
            builder.store(ir.Constant(i64, 0), boff)
            builder.store(first_v, left)
            with cgutils.for_range(builder, kc_v) as loop:
                arow = at(A, builder.mul(loop.index, lda_v))
                av = [vload(at(arow, h * width)) for h in range(v)]
                brow = at(B, builder.load(boff))
                step = builder.add(builder.load(boff), ldb_v)
                rest = builder.sub(builder.load(left), ir.Constant(i64, 1))
                end = builder.icmp_signed("==", rest, ir.Constant(i64, 0))  # the segment's last row
                builder.store(builder.select(end, builder.add(step, jump_v), step), boff)
                builder.store(builder.select(end, seg_v, rest), left)
                for j in range(n):
                    bj = builder.load(at(brow, builder.mul(ir.Constant(i64, j), ldj_v)))
                    bj = builder.insert_element(undef, bj, ir.Constant(i32, 0))
                    bj = builder.shuffle_vector(bj, undef, splat)
                    for h in range(v):
                        builder.store(builder.call(fma, [av[h], bj, builder.load(accs[j][h])]), accs[j][h])
            for j in range(n):
                for h in range(v):
                    vstore(builder.load(accs[j][h]), at(cols[j], h * width))

        for v in (1, 2):
            for n in range(1, NC + 1):
                match = builder.and_(builder.icmp_signed("==", nc_v, ir.Constant(nc_v.type, n)),
                                     builder.icmp_signed("==", vec_v, ir.Constant(vec_v.type, v)))
                with builder.if_then(match):
                    columns(n, v)
        return context.get_dummy_value()

    return sig, codegen


@njit(nogil=True, cache=True)
def _segments(Ap, M, K, B, b0, seg, seg_stride, ldb, N, scratch, out):
    """``out[m N + j] = sum_k A[m, k] B[b0 + (k // seg) seg_stride + (k % seg) ldb + j]``: A (M x K) packed by
    :func:`pack`, B's K rows in segments of `seg` rows `ldb` apart, the segments `seg_stride` apart, in a flat
    array (read only where the product needs it). `scratch` holds :func:`scratch_size` elements (C by columns, a
    panel's rows contiguous)."""
    mr = _rows(Ap.itemsize)
    kc = _block(Ap.itemsize)
    full, tail = M // mr, _tail(M, mr)
    panels = full + (1 if tail > 0 else 0)
    ldc = full * mr + tail
    if K == 0:
        for q in range(M * N):
            out[q] = 0.0
        return
    groups = (N + NC - 1) // NC  # the columns in groups as even as can be (no tile of one column beside six)
    jump = seg_stride - seg * ldb  # from the row after a segment's last to the next segment's first
    offset = 0
    for k0 in range(0, K, kc):
        kb = min(kc, K - k0)
        s, r = k0 // seg, k0 % seg  # the block's first row: segment s, its row r
        for p in range(panels):
            rows = mr if p < full else tail  # the tail: half a panel (one vector) or a whole one
            j = 0
            for g in range(groups):
                nc = (N - j) // (groups - g)
                _tile(nc, 2 * rows // mr, Ap, offset + p * mr * kb, rows, B, b0 + s * seg_stride + r * ldb + j, ldb,
                      1, seg - r, seg, jump, scratch, j * ldc + p * mr, ldc, kb, 1 if k0 > 0 else 0)
                j += nc
        offset += ldc * kb
    for m in range(M):
        for j in range(N):
            out[m * N + j] = scratch[j * ldc + m]


@njit(nogil=True, cache=True)
def product(Ap, M, K, B, ldb, N, scratch, out):
    """``out[m N + j] = sum_k A[m, k] B[k ldb + j]`` for m < M, j < N: A (M x K) packed by :func:`pack`, B's K
    rows `ldb` apart in a flat array (read only where the product needs it). `scratch` holds
    :func:`scratch_size` elements (C by columns, a panel's rows contiguous)."""
    _segments(Ap, M, K, B, 0, max(K, 1), 0, ldb, N, scratch, out)


@njit(nogil=True, cache=True)
def windows_product(Ap, M, hist, start, length, N, scratch, out):
    """``out[m N + j] = sum_{c, l} A[m, c length + l] hist[c, start + l + j]``: A (M x C length) packed by
    :func:`pack` times the N windows of `length` samples of the channel-major history `hist` (C x time, C-ordered)
    that start at columns ``start + j``, read where they lie (the Toeplitz matrix of the windows, never copied:
    its row c length + l is hist[c] from start + l)."""
    C, T = hist.shape
    _segments(Ap, M, C * length, hist.reshape(C * T), start, length, T, 1, N, scratch, out)


WINDOWS_NC = 4  # windows per tile in weighted_windows: 8 accumulators hide the FMA's latency, (4 - 1) steps of zeros


@njit(nogil=True, cache=True)
def weighted_windows(X, start, step, count, w, taps, out):
    """``out[m P + c] = sum_{k < taps} h[k] X[start + m step + k, c]`` for m < count and every column c of X
    (2-D, C-ordered, float like `w`), P = :func:`padded` (the columns), h = ``w[G:G + taps]``, G = (WINDOWS_NC
    - 1) step, `w` zero elsewhere (2 G + taps): windows of X's rows, `step` rows apart, each weighted by h (a
    polyphase FIR's outputs). The columns lie in the tile's vector lanes, a panel of MR at a time; WINDOWS_NC
    windows at once are the tile's columns, their taps `w` read `step` back per column, so that each row of their
    span (zero taps where a window does not reach) costs two vector loads, WINDOWS_NC broadcasts and 2 WINDOWS_NC
    multiply-adds into independent sums (one window's two sums would wait on the multiply-add's latency at every
    row); a panel's rows over all the windows stay in the caches (X's rows may be long: a whole window of them
    may not). The last panel reads past X's last column into the next row, and past X's end on its last row:
    X's memory must go on for a row more (those lanes' sums land in `out`'s padding)."""
    C = X.shape[1]
    P = padded_columns(C, X.itemsize)
    mr = _rows(X.itemsize)
    flat = X.reshape(X.shape[0] * C)
    G = (WINDOWS_NC - 1) * step
    for p in range(0, P, mr):
        for m in range(0, count, WINDOWS_NC):
            nc = min(WINDOWS_NC, count - m)
            span = taps + (nc - 1) * step
            _tile(nc, 2, flat, (start + m * step) * C + p, C, w, G, 1, -step, span, span, 0, out, m * P + p, P, span,
                  0)


@njit(cache=True)
def padded_columns(columns, itemsize):
    """`columns` rounded up to the tile's panel of rows (MR) for elements of `itemsize` bytes."""
    mr = _rows(itemsize)
    return (columns + mr - 1) // mr * mr


def padded(columns, dtype):
    """`columns` rounded up to the tile's panel of rows (MR) for `dtype`."""
    return int(padded_columns(int(columns), np.dtype(dtype).itemsize))
