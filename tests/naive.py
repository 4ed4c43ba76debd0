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


def felms(p, x, G, H_i, H, W0, alpha, gamma, adapt=True, update=1, precondition=None, equalise=None, tonewise=None):
    """The FELMS of docs/design.md section 6, sample by sample, on whole signals (zero initial state).

    p (N x N_i), x (N x R), G (L_g, M_o, N_i), H_i (L_i, M_o, A), H (J, M_o, A), W0 (K, A, R).
    With `update` > 1, W changes at the end of every `update` samples: leakage gamma per sample and the
    summed gradient of those samples. With `precondition` (P, D), P (Lp, A, A), the filtered error f(n)
    becomes sum_l P_l f(n - l) before the gradient, which meets x D samples later. With `equalise` Q
    (R K x R K, row r K + k: lag k of reference r), each update's summed gradient over the taps is times Q. With
    `tonewise` (targets (T, A, A), w (T,)), one reference: each update's summed gradient over the taps, a sum of
    the tones' sinusoids Re(z_t e^{-j w_t k}) (solved by least squares), becomes the least-norm taps whose response
    at tone t is K/2 targets[t] conj(z_t).
    Returns u (N x A), e (N x M_o) and the final W.
    """
    W = W0.copy()
    N = len(p)
    K, A, R = W.shape
    J = H.shape[0]
    u = np.zeros((N, A))
    e = np.zeros((N, G.shape[1]))
    step = np.zeros_like(W)
    fs = np.zeros((N, A))  # f before the preconditioner
    P, D = (np.zeros((1, A, A)), 0) if precondition is None else precondition

    def past(sig, n, j):
        return sig[n - j] if n - j >= 0 else np.zeros(sig.shape[1])

    for n in range(N):
        u[n] = sum(W[k] @ past(x, n, k) for k in range(K))
        e[n] = sum(G[j] @ past(p, n, j) for j in range(G.shape[0])) + \
            sum(H_i[j] @ past(u, n, j) for j in range(H_i.shape[0]))
        if adapt:
            fs[n] = sum(H[j].T @ past(e, n, J - 1 - j) for j in range(J))
            f = fs[n] if precondition is None else sum(P[q] @ past(fs, n, q) for q in range(len(P)))
            for k in range(K):
                step[k] += np.outer(f, past(x, n, J - 1 + D + k))
        if (n + 1) % update == 0:
            if tonewise is not None:
                targets, w = tonewise
                k = np.arange(K)
                T = len(w)
                C = np.linalg.lstsq(np.concatenate([np.cos(np.outer(k, w)), np.sin(np.outer(k, w))], axis=1),
                                    step[:, :, 0], rcond=None)[0]  # 2T x A
                y = np.stack([targets[t] @ np.conj(C[t] + 1j * C[T + t]) for t in range(T)]) * K / 2
                M = np.concatenate([np.cos(np.outer(w, k)), -np.sin(np.outer(w, k))])  # 2T x K
                step = np.linalg.lstsq(M, np.concatenate([y.real, y.imag]), rcond=None)[0][:, :, None]
            if equalise is not None:  # (K, A, R) -> A x (R K), times Q, and back
                flat = step.transpose(1, 2, 0).reshape(A, R * K) @ equalise
                step = flat.reshape(A, R, K).transpose(2, 0, 1).copy()
            W = gamma ** (update if adapt else 0) * W - alpha * step
            step[...] = 0.0
    return u, e, W
