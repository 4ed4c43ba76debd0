"""The FELMS's arrays: paths and filters laid out for :func:`anc_audio.control.kernels.felms`, and its state.

The kernel multiplies matrices by windows of the channel-major histories
(channels x time): a window of L samples flattened channel by channel
(oldest sample first) is one row, or column, of a Toeplitz matrix. So the
lag-first FIRs of the paper (G (L_g, M_o, N_i), H_i (L_i, M_o, A), H (J, M_o,
A), W (K, A, R)) are stored as

- GH (C L, M_o), C = N_i + A: row c L + j' holds lag L-1-j' of G (c < N_i)
  or of H_i (the rest), L = max(L_g, L_i), the shorter one zero-padded;
- Hm (M_o J, A): row m J + j' holds H[j', m] (the oldest e meets H_0);
- WmT (A, R K): column r K + k' holds W[K-1-k', :, r].

On a core with AVX2 and FMA the two large products (e from GH, f from Hm)
read packed copies of GH and Hm (:mod:`anc_audio.dsp.gemm`: the paths stay,
so they are packed once, where BLAS packs them at every call) and the
windows where they lie in the histories (never copied into a Toeplitz
matrix), for any number of samples per call: on paper-config1 at 256-frame
blocks (6 or 7 samples per call) one thread ran its GH product 9 times faster
than OpenBLAS, at 32 samples 2 times (an AVX-512 core; on an AVX2 one, 90 and
84 GFLOP/s against BLAS's 62 and 59 at 32). Elsewhere the products run
through BLAS, GH and Hm transposed (and the windows columns) when a product
spans ACROSS_ROWS samples or more: one-thread OpenBLAS ran (16 outputs x
1024) products of 6 samples 1.3-2.3 times faster with the windows as rows,
and (324 x 11392) products of 32 samples about 2 times faster with them as
columns. The plain GH and Hm stay beside the packed copies (twice the paths'
memory), read only where the products run through BLAS.

:class:`Felms` builds that once, preallocates the histories and scratch for
`max_rows` control samples per call, and hands the kernel its arguments
(:class:`~anc_audio.control.kernels.FelmsArrays`, :attr:`Felms.arrays`).
"""

from dataclasses import dataclass

import numpy as np

from . import kernels
from ..dsp import gemm
from ..dsp.fir import response
from .kernels import (ACROSS, EQUALISE, FELMS_SLOTS, FILLED, PACKED, PRE_DELAY, PRECONDITION, TAPS_W, TONEWISE,
                      UPDATE, WIN_E, WIN_Z)

PRECISIONS = {"float64": np.float64, "float32": np.float32}
ACROSS_ROWS = 16  # samples per product from which the windows are columns


class Felms:
    """State of one filtered-error LMS.

    Parameters
    ----------
    G, H_i, H : ndarray
        Lag-first FIRs at the control rate, as above.
    taps : int
        K, the control filters' length.
    references : int
        R.
    update : int
        Control samples per W update (1: the per-sample FELMS).
    max_rows : int
        The most control samples one call passes.
    precision : 'float64' or 'float32'
        Of the paths, filters, histories and products; float32 halves the
        memory the products stream and doubles BLAS throughput on large rigs.
    precondition : (ndarray, int), optional
        (P, D): P (Lp, A, A), the filtered error f(n) becomes sum_l P_l f(n - l)
        before the gradient, which then meets x D samples later (the filter's
        delay; see :func:`tonal_preconditioner`, :func:`band_preconditioner`);
        None: the plain FELMS.
    packed : bool, optional
        The two large products through packed path matrices (True, the
        windows then columns) or BLAS (False); None: packed where the core
        suits the tile (:func:`anc_audio.dsp.gemm.suits_host`).
    """

    def __init__(self, G, H_i, H, taps, references=1, update=1, max_rows=16, precision="float64",
                 precondition=None, packed=None):
        if precision not in PRECISIONS:
            raise ValueError(f"precision {precision!r}: one of {', '.join(PRECISIONS)}")
        dt = PRECISIONS[precision]
        Lg, Mo, Ni = G.shape
        Li, _, A = H_i.shape
        J = H.shape[0]
        K, R = int(taps), int(references)
        L = max(Lg, Li)
        C = Ni + A
        self.shape = dict(inner=Ni, outer=Mo, actuators=A, references=R, taps=K, L=L, J=J)
        rows = int(max_rows)
        self.dtype = dt
        self.packed = bool(gemm.suits_host() if packed is None else packed)
        self.across = rows >= ACROSS_ROWS or self.packed
        GH, Hm = self.layout(G, H_i, H)
        self.WmT = np.zeros((A, R * K), dt)
        self.GamT = np.zeros_like(self.WmT)
        self.GtT = np.zeros_like(self.WmT)
        P, D = self.preconditioner_layout(precondition)
        Pt, Qt = self.tonewise_layout(precondition)
        self.delay = D
        depth = max(L - 1, J + K - 2 + D, 1)
        self.zh = np.zeros((C, depth + rows), dt)
        self.eh = np.zeros((Mo, depth + rows), dt)
        self.xh = np.zeros((R, depth + rows), dt)
        # the windows copied: x's only where the large products read theirs in the histories (packed)
        self.work = np.zeros(rows * (K * R if self.packed else max(L * C, J * Mo, K * R)), dt)
        self.uo, self.eo, self.fo = np.zeros(rows * A, dt), np.zeros(rows * Mo, dt), np.zeros(rows * A, dt)
        self.ist = np.zeros(FELMS_SLOTS, np.int64)
        self.ist[ACROSS] = int(self.across)
        self.ist[FILLED] = depth
        self.ist[WIN_Z], self.ist[WIN_E], self.ist[TAPS_W], self.ist[UPDATE] = L, J, K, max(int(update), 1)
        self.ist[PRECONDITION] = int(precondition is not None and not isinstance(precondition, Tonewise))
        self.ist[TONEWISE] = len(precondition.w) if isinstance(precondition, Tonewise) else 0
        self.ist[PRE_DELAY] = D
        self.ist[PACKED] = int(self.packed)
        pw = gemm.scratch_size(max(Mo, A), rows, dt) if self.packed else 0
        self.fh, self.fw = np.zeros((max(P.shape[0] - 1, 0), A), dt), np.zeros(3 * rows * A, dt)
        self.Q = np.eye(R * K, dtype=dt)  # the reference's equaliser, in the layout of WmT's columns (off: unused)
        self.arrays = kernels.FelmsArrays(GH, Hm, self.WmT, self.GamT, self.zh, self.eh, self.xh, self.work,
                                          self.uo, self.eo, self.fo, self.GtT, self.ist, P, self.fh, self.fw, self.Q,
                                          *self.packed_copies(GH, Hm), np.zeros(pw, dt), Pt, Qt,
                                          np.zeros((2, A, R * K), dt))

    @property
    def GH(self):
        """[G H_i] in the kernel's layout (see the module)."""
        return self.arrays.GH

    @property
    def Hm(self):
        """H in the kernel's layout."""
        return self.arrays.Hm

    def with_paths(self, G, H_i, H, precondition=None):
        """New kernel arrays for the paths G, H_i, H (and preconditioner), the state (histories, W, f) kept:
        made aside, then :attr:`arrays`; a caller hands the returned tuple to the kernel from its next call."""
        GH, Hm = self.layout(G, H_i, H)
        P, D = self.preconditioner_layout(precondition)
        Pt, Qt = self.tonewise_layout(precondition)
        if P.shape[0] - 1 != self.fh.shape[0] or D != self.delay or Pt.shape != self.arrays.Pt.shape:
            raise ValueError(f"a preconditioner of {P.shape[0]} taps, {D} samples of delay and {Pt.shape[0] // 2} "
                             f"tones in a FELMS built for {self.fh.shape[0] + 1}, {self.delay} and "
                             f"{self.arrays.Pt.shape[0] // 2}")
        GHp, Hmp = self.packed_copies(GH, Hm)
        self.arrays = self.arrays._replace(GH=GH, Hm=Hm, P=P, GHp=GHp, Hmp=Hmp, Pt=Pt, Qt=Qt)
        return self.arrays

    def packed_copies(self, GH, Hm):
        """GH's and Hm's packed copies (:func:`anc_audio.dsp.gemm.pack`; empty when not :attr:`packed`)."""
        if not self.packed:
            return np.zeros(0, self.dtype), np.zeros(0, self.dtype)
        return gemm.pack(GH), gemm.pack(Hm)

    def layout(self, G, H_i, H):
        """GH and Hm for the paths G, H_i, H (lag-first), in this FELMS's layout (see the module); the
        lengths may be shorter than this FELMS's L and J (zero-padded), never longer."""
        s = self.shape
        Ni, Mo, A, L, J = s["inner"], s["outer"], s["actuators"], s["L"], s["J"]
        Lg, Li = G.shape[0], H_i.shape[0]
        if G.shape[1:] != (Mo, Ni) or H_i.shape[1:] != (Mo, A) or H.shape[1:] != (Mo, A) or max(Lg, Li) > L \
                or H.shape[0] > J:
            raise ValueError(f"paths {G.shape}, {H_i.shape}, {H.shape} do not fit a FELMS of {Ni} inner, {Mo} outer "
                             f"mics, {A} actuators, {L} and {J} lags")
        GH = np.zeros((Ni + A, L, Mo))
        GH[:Ni, L - Lg:] = G[::-1].transpose(2, 0, 1)
        GH[Ni:, L - Li:] = H_i[::-1].transpose(2, 0, 1)
        Hfull = np.zeros((J, Mo, A))
        Hfull[:H.shape[0]] = H
        GH, Hm = GH.reshape((Ni + A) * L, Mo), Hfull.transpose(1, 0, 2).reshape(Mo * J, A)
        return (np.ascontiguousarray(GH.T if self.across else GH, self.dtype),
                np.ascontiguousarray(Hm.T if self.across else Hm, self.dtype))

    def preconditioner_layout(self, precondition):
        """(P, D): the taps in this FELMS's layout and precision (each transposed when the samples are rows)
        and the delay; one zero tap and no delay for None (or a :class:`Tonewise`: no filter)."""
        A = self.shape["actuators"]
        if precondition is None or isinstance(precondition, Tonewise):
            return np.zeros((1, A, A), self.dtype), 0
        P, D = np.asarray(precondition[0], float), int(precondition[1])
        if P.ndim != 3 or P.shape[1:] != (A, A) or D < 0:
            raise ValueError(f"preconditioner of shape {P.shape}, delay {D}: expected taps x {A} x {A}, delay >= 0")
        return np.ascontiguousarray(P if self.across else P.transpose(0, 2, 1), self.dtype), D

    def tonewise_layout(self, precondition):
        """(Pt, Qt) of a :class:`Tonewise` preconditioner for the kernel (``_tonewise``): Re(T_t) then Im(T_t), T_t
        tone t's target, and R_t then S_t over the taps, in WmT's column layout; a zero matrix of each for anything
        else.

        The summed gradient over an update block, Gam (A x K, lag k), is exactly sum_t Re(z_t e^{-j w_t k}) for a
        reference of those tones: z_t = Gam (u_t + j v_t), [u v] the pseudo-inverse of the transposed K x 2T basis
        E = [cos(w_t k) | sin(w_t k)]. The plain update moves each W(w_t) = sum_k W_k e^{-j w_t k} by about
        -alpha K/2 conj(z_t), and the other tones' too (a few taps cannot tell close tones apart: the reference's
        autocorrelation is ill-conditioned). Here W(w_t) moves by exactly -alpha K/2 y_t, y_t = T_t conj(z_t), and
        no other tone's: the taps' change is the least-norm one, [Re y | Im y] times the pseudo-inverse of the
        K x 2T map M = [cos(w_t k) | -sin(w_t k)] from taps to responses (transposed; rows rho_t, iota_t). So
        Gam' = sum_t Re(T_t) Gam R_t + Im(T_t) Gam S_t, R_t = K/2 (u_t rho_t^T - v_t iota_t^T),
        S_t = K/2 (v_t rho_t^T + u_t iota_t^T)."""
        A, K, R = self.shape["actuators"], self.shape["taps"], self.shape["references"]
        if not isinstance(precondition, Tonewise):
            return np.zeros((1, A, A), self.dtype), np.zeros((1, R * K, R * K), self.dtype)
        w = np.asarray(precondition.w, float)
        T = len(w)
        if R != 1 or K < 2 * T:
            raise ValueError(f"a tone-wise preconditioner of {T} tones needs one reference and 2 x {T} taps at "
                             f"least, not {R} and {K}")
        k = np.arange(K)
        c, sn = np.cos(np.outer(k, w)), np.sin(np.outer(k, w))
        uv = np.linalg.pinv(np.concatenate([c, sn], axis=1).T)  # K x 2T: z_t = Gam (u_t + j v_t)
        dual = np.linalg.pinv(np.concatenate([c, -sn], axis=1))  # 2T x K: taps from the responses wanted
        u, v, rho, iota = uv[:, :T], uv[:, T:], dual[:T], dual[T:]
        order = np.arange(K)[::-1]  # WmT's column k' is lag K-1-k'
        Rt = [K / 2 * (np.outer(u[:, t], rho[t]) - np.outer(v[:, t], iota[t])) for t in range(T)]
        St = [K / 2 * (np.outer(v[:, t], rho[t]) + np.outer(u[:, t], iota[t])) for t in range(T)]
        targets = np.asarray(precondition.targets)
        Pt = np.concatenate([targets.real, targets.imag])
        Qt = np.stack([m[np.ix_(order, order)] for m in Rt + St])
        return np.ascontiguousarray(Pt, self.dtype), np.ascontiguousarray(Qt, self.dtype)

    def equalise(self, Q):
        """Multiply each update block's summed gradient over the taps by `Q` (R K x R K, lag-first: row r K + k
        is lag k of reference r; see :func:`reference_equaliser`), from the kernel's next update on; None: not.
        Written in place (the main thread, before adaptation starts or while it is held)."""
        if Q is None:
            self.ist[EQUALISE] = 0
            return
        K, R = self.shape["taps"], self.shape["references"]
        Q = np.asarray(Q, float)
        if Q.shape != (R * K, R * K):
            raise ValueError(f"an equaliser of shape {Q.shape} for {R} reference(s) of {K} taps")
        order = (np.arange(R)[:, None] * K + np.arange(K)[::-1][None, :]).ravel()  # WmT's column r K + k': lag K-1-k'
        self.Q[...] = Q[np.ix_(order, order)]
        self.ist[EQUALISE] = 1

    def run(self, p, x, alpha, gamma, adapt=True):
        """Run the kernel over whole signals (any length: in calls of at most `max_rows`); returns u and e."""
        p, x = np.ascontiguousarray(p, float), np.ascontiguousarray(x, float)
        u = np.zeros((len(p), self.shape["actuators"]))
        e = np.zeros((len(p), self.shape["outer"]))
        step = self.uo.shape[0] // self.shape["actuators"]
        for i in range(0, len(p), step):
            kernels.felms(p[i:i + step], x[i:i + step], self.arrays, float(alpha), float(gamma), int(adapt),
                          u[i:i + step], e[i:i + step])
        return u, e

    @property
    def W(self):
        """The control filters, lag first: (K, A, R)."""
        K, R = self.shape["taps"], self.shape["references"]
        return self.WmT.astype(float).reshape(-1, R, K)[:, :, ::-1].transpose(2, 0, 1)

    @W.setter
    def W(self, W):
        K, A, R = W.shape
        self.WmT[...] = np.asarray(W)[::-1].transpose(1, 2, 0).reshape(A, R * K)

    def state_arrays(self):
        """Everything a run changes (for saving and restoring around a warm-up)."""
        return (self.WmT, self.GamT, self.zh, self.eh, self.xh, self.ist, self.fh)

    def flops_per_sample(self):
        """Floating-point operations per control sample while adapting (multiply-adds count two)."""
        s = self.shape
        C = s["inner"] + s["actuators"]
        taps = self.arrays.P.shape[0] if self.ist[PRECONDITION] else 0
        precondition = taps * s["actuators"] ** 2  # sum_l P_l f(n - l)
        KR = s["taps"] * s["references"]
        equalise = s["actuators"] * KR * KR / self.ist[UPDATE] if self.ist[EQUALISE] else 0.0  # once per update
        A = s["actuators"]  # tone by tone, once per update: 2 T (A x A) (A x R K) and (A x R K) (R K x R K)
        tonewise = 2 * self.ist[TONEWISE] * (A * A * KR + A * KR * KR) / self.ist[UPDATE]
        return 2 * (s["L"] * C * s["outer"] + s["J"] * s["outer"] * s["actuators"]
                    + 2 * KR * s["actuators"] + precondition + equalise + tonewise)


def reference_equaliser(autocorrelation, taps, eps):
    """Q = (1 + eps) (R_xx + eps lambda_max I)^-1: R_xx the K x K Toeplitz matrix of one reference's
    `autocorrelation` (lags 0 .. K-1 at least), its eigenvalues lambda; the equalised gradient's modes then have
    the gains lambda (1 + eps) / (lambda + eps lambda_max) <= 1, 1 for the strongest, and those of the band's edges,
    where band-limited noise has little power for a K-tap filter, nearly as much instead of a tenth."""
    from scipy.linalg import toeplitz

    r = np.asarray(autocorrelation, float)[:taps]
    Rxx = toeplitz(r)
    lam = np.linalg.eigvalsh(Rxx)[-1]
    if not lam > 0:
        raise ValueError("a reference without power cannot be equalised")
    return (1.0 + eps) * np.linalg.inv(Rxx + eps * lam * np.eye(taps))


TONE_TAPS = 4  # taps of the preconditioner per tone, for several tones, as a filter (tonal_preconditioner)


@dataclass(frozen=True)
class Tonewise:
    """Several tones preconditioned at each update, not by a filter on f (:meth:`Felms.tonewise_layout`): tone t's
    target (H_t^H H_t)^-1 on the modes kept (:func:`tone_targets`), complex (T, A, A), at w[t] rad per sample.
    A filter whose response meets every tone's target has a phase that runs fast between them: its delay at the
    tones (11 samples for 12 least-norm taps) halved the stability margin of paper-config3-harmonics and made
    active-wall's three tones diverge at a fifth of the auto step."""

    targets: np.ndarray
    w: np.ndarray


def tone_targets(H_f0, delta):
    """(H^H H)^-1 on the modes of H whose gain s^2 is at least `delta` (absolute), zero on the others, for each
    H of the stack `H_f0` (T, M_o, A) or the one H (M_o, A): complex (T, A, A)."""
    H_f0 = np.asarray(H_f0)
    stack = H_f0[None] if H_f0.ndim == 2 else H_f0
    targets = []
    for H in stack:
        _, sv, Vh = np.linalg.svd(H, full_matrices=True)
        s2 = np.zeros(Vh.shape[0])
        s2[:len(sv)] = sv**2
        inv = np.where(s2 >= delta, 1.0 / np.maximum(s2, 1e-300), 0.0)  # modes weaker than delta: left alone
        targets.append((Vh.conj().T * inv) @ Vh)
    return np.stack(targets)


def tonal_preconditioner(H_f0, w0, delta):
    """(P, 0): P (L, A, A) real, the filter P_0 + P_1 z^-1 + ... + P_{L-1} z^{-(L-1)} whose response at each
    tone w0[t] (rad per control sample; one tone: a number, then L = 2) is the inverse of H^H H, H = H_f0[t]
    (M_o x A) there, on the modes of H whose gain s^2 is at least `delta` (absolute, in units of |H|^2), and zero
    on the others: the filtered error through it makes every mode kept converge at one rate, and leaves the
    weaker ones alone (they would cost much drive for little, and are the least well known). At the tones the
    phase is matched: no delay (between them the reference has no power)."""
    ws = np.atleast_1d(np.asarray(w0, float))
    targets = tone_targets(H_f0, delta)
    T, A = len(ws), targets.shape[2]
    # sum_l P_l exp(-j w_t l) = target_t for every tone: 2T real equations for the L taps of each entry. One
    # tone: L = 2, exact. Several: L = TONE_TAPS per tone, the least-norm taps (2T taps solve it too, with
    # gains between the tones so large that the noise through them made paper-config3's harmonics diverge at
    # twice the auto step; with 4 per tone three times it converges)
    L = 2 if T == 1 else TONE_TAPS * T
    E = np.exp(-1j * np.outer(ws, np.arange(L)))
    M = np.concatenate([E.real, E.imag])
    rhs = np.stack(targets).reshape(T, A * A)
    P = np.linalg.lstsq(M, np.concatenate([rhs.real, rhs.imag]), rcond=None)[0]
    return P.reshape(L, A, A), 0


BAND_TAPS = 64  # of the broadband preconditioner (53 ms at 1.2 kHz), its delay half of them
BAND_OUT_WEIGHT = 0.03  # weight of the frequencies outside the band (the reference has no power there)


def band_preconditioner(H, band_hz, rate_hz, delta, taps=BAND_TAPS):
    """(P, D): P (taps, A, A) real, a causal FIR whose response over the band is (H^H H + delta I)^-1 e^{-j w D}
    at every frequency, H the lag-first FIR (J, M_o, A) of the path to the estimate and `delta` absolute (in
    units of |H|^2), D = taps // 2 samples: least squares on a grid of the band (and towards zero outside
    it, lightly weighted). Through it every mode of H at every frequency of the band converges at one rate;
    the gradient then meets the reference D samples later."""
    A = H.shape[2]
    D = taps // 2
    f = np.linspace(0.0, rate_hz / 2, 8 * taps + 1)
    inband = (f >= band_hz[0]) & (f <= band_hz[1])
    Hf = response(H, f, rate_hz)  # (F, M_o, A)
    target = np.zeros((len(f), A, A), complex)
    for q in np.flatnonzero(inband):
        target[q] = np.linalg.inv(Hf[q].conj().T @ Hf[q] + delta * np.eye(A)) * np.exp(-2j * np.pi * f[q] * D / rate_hz)
    w = np.where(inband, 1.0, BAND_OUT_WEIGHT)
    rows = np.exp(-2j * np.pi * np.outer(f, np.arange(taps)) / rate_hz) * w[:, None]
    M = np.concatenate([rows.real, rows.imag])
    rhs = (target * w[:, None, None]).reshape(len(f), A * A)
    P = np.linalg.lstsq(M, np.concatenate([rhs.real, rhs.imag]), rcond=None)[0]
    return P.reshape(taps, A, A), D
