"""Compiled stage of the block kernel that makes the reference x (docs/design.md section 6): read from the
reference input, that of an acoustic reference with the loudspeakers' feedback into its mic removed,
generated (the mean of unit sines at the tones, or band-limited noise), or synthesised at the frequency tracked
from the inner mics (an internal reference). Called by :func:`anc_audio.control.kernels.process_block`; numba
only."""

from collections import namedtuple

import numpy as np
from numba import float64, njit, uint64

from .slots import CONTROL_INDEX, REF_TONE, REF_TRACK, TR_ERROR, TR_OMEGA, TR_PHASE, TR_RAMP

_OPTS = dict(nogil=True, cache=True)  # never fastmath: it would hide a NaN from a diverging filter

Noise = namedtuple("Noise", "h ring rng tones")
Noise.__doc__ = """The generated reference: the mean of unit sines at the `tones` (Hz: the control frequency, or a
machine's harmonics), or broadband, white noise from the xorshift64* state ``rng[0]`` through the FIR `h`, whose
doubled ring is `ring` (its position ``rng[1]``)."""
Feedback = namedtuple("Feedback", "delay h hist pos")
Feedback.__doc__ = """The loudspeakers' feedback into an acoustic reference's mic, removed from what it reads: per
actuator a FIR `h` (A x K) after `delay` (A, control samples, each at least a block's samples: the drives it needs
are those of the blocks before), over the drives as played in the doubled ring `hist` (A x 2 L, L the longest
delay + K; the newest sample at ``pos[0]``). No taps (K = 0): nothing removed."""
Tracker = namedtuple("Tracker", "state lp gains")
Tracker.__doc__ = """An internal reference's frequency-locked loop: the state (slots TR_PHASE ..), per inner mic its
baseband (the mic times exp(-j phase) through two one-pole low-passes: re, im of each, then the last output's re,
im: `lp`, mics x 6), and `gains`: k1, k2 (the loop's proportional and ramp gains), the low-pass's pole, the
lowest and highest frequency allowed (rad per control sample)."""
Reference = namedtuple("Reference", "noise feedback tracker")
Reference.__doc__ = """The reference stage's arrays: the generated reference's (Noise), the feedback's (Feedback) and
the tracker's (Tracker)."""


@njit(float64(uint64[::1]), **_OPTS)
def _uniform(rng):
    """Uniform in [0, 1) from the xorshift64* state ``rng[0]``."""
    s = rng[0]
    s ^= s >> np.uint64(12)
    s ^= s << np.uint64(25)
    s ^= s >> np.uint64(27)
    rng[0] = s
    return ((s * np.uint64(2685821657736338717)) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(float64(uint64[::1]), **_OPTS)
def gaussian(rng):
    """A standard normal sample from the xorshift64* generator whose state is ``rng[0]`` (Box-Muller)."""
    u1 = _uniform(rng)
    u2 = _uniform(rng)
    return np.sqrt(-2.0 * np.log(1.0 - u1)) * np.cos(2.0 * np.pi * u2)


@njit(**_OPTS)
def feedback_at(fb, n):
    """The feedback of the drives into the reference mic at sample n of this block (n < every delay): sum over
    actuators a and taps j of h[a, j] u_a(n - delay_a - j), u_a(-1) the newest drive in the ring."""
    h, hist = fb.h, fb.hist
    L = hist.shape[1] // 2
    top = fb.pos[0] + L + n + 1  # ring index of u(n - 0) as if it were there: age 0 is u(-1) at pos + L
    acc = 0.0
    for a in range(h.shape[0]):
        base = top - fb.delay[a]
        for j in range(h.shape[1]):
            acc += h[a, j] * hist[a, base - j]
    return acc


@njit(**_OPTS)
def feedback_push(fb, u, k):
    """The block's k drives as played (u: k x A + 1, its first A columns) into the feedback's ring."""
    if fb.h.shape[1] == 0:
        return
    hist = fb.hist
    L = hist.shape[1] // 2
    for n in range(k):
        q = (fb.pos[0] + 1) % L
        fb.pos[0] = q
        for a in range(fb.h.shape[0]):
            hist[a, q] = u[n, a]
            hist[a, q + L] = u[n, a]


@njit(**_OPTS)
def track(tr, mics, n_i):
    """One control sample of the frequency-locked loop on the inner mics (`mics`, the first n_i used): each
    mic's baseband z_m at the synthesised tone's phase; the frequency error, arg sum_m z_m(n) conj z_m(n - 1)
    (the rate at which the primary's phasor turns against the tone: every mic's, weighted by its power), drives
    the tone's frequency (proportional) and its rate of change (integral: a glide is followed without lag)."""
    st, lp, g = tr.state, tr.lp, tr.gains
    ph = st[TR_PHASE]
    c, s = np.cos(ph), -np.sin(ph)
    a = g[2]
    d_re, d_im = 0.0, 0.0
    for m in range(n_i):
        v = mics[m]
        lp[m, 0] = a * lp[m, 0] + (1.0 - a) * v * c
        lp[m, 1] = a * lp[m, 1] + (1.0 - a) * v * s
        lp[m, 2] = a * lp[m, 2] + (1.0 - a) * lp[m, 0]
        lp[m, 3] = a * lp[m, 3] + (1.0 - a) * lp[m, 1]
        zr, zi = lp[m, 2], lp[m, 3]
        d_re += zr * lp[m, 4] + zi * lp[m, 5]  # z(n) conj z(n - 1)
        d_im += zi * lp[m, 4] - zr * lp[m, 5]
        lp[m, 4], lp[m, 5] = zr, zi
    err = np.arctan2(d_im, d_re) if d_re != 0.0 or d_im != 0.0 else 0.0
    st[TR_ERROR] = err
    st[TR_RAMP] += g[1] * err
    w = st[TR_OMEGA] + g[0] * err + st[TR_RAMP]
    st[TR_OMEGA] = min(max(w, g[3]), g[4])
    ph += st[TR_OMEGA]
    if ph > np.pi:
        ph -= 2.0 * np.pi
    st[TR_PHASE] = ph


@njit(**_OPTS)
def reference(x, k, dec_out, io, ref, state, settings):
    """The block's k reference samples into `x`: read from the reference input (less the loudspeakers'
    feedback, for an acoustic reference), or generated (the mean of the tones, or the band-limited noise)."""
    noise, fb = ref.noise, ref.feedback
    h, ring, rng, tones = noise.h, noise.ring, noise.rng, noise.tones
    T = tones.shape[0]
    M = h.shape[0]
    cancel = fb.h.shape[1] > 0
    for n in range(k):
        if io.ref_col >= 0:
            x[n, 0] = dec_out[n, io.ref_col]
            if cancel:
                x[n, 0] -= feedback_at(fb, n)
        elif io.ref_col == REF_TRACK:
            x[n, 0] = np.sin(ref.tracker.state[TR_PHASE])
            track(ref.tracker, dec_out[n], io.inner)
        elif io.ref_col == REF_TONE:
            acc = 0.0
            for t in range(T):
                acc += np.sin(2.0 * np.pi * tones[t] / settings.rate_hz * state[CONTROL_INDEX])
            x[n, 0] = acc / T
        else:
            q = int(rng[1]) + 1
            if q == M:
                q = 0
            rng[1] = q
            v = gaussian(rng)
            ring[q] = v
            ring[q + M] = v
            acc = 0.0
            for j in range(M):  # newest at q + M
                acc += h[j] * ring[q + M - j]
            x[n, 0] = min(1.0, max(-1.0, acc))
        state[CONTROL_INDEX] += 1.0
