"""The estimate's health during a run: do the mics still read what the calibration says they should?

The calibration holds, at f0, what every mic reads per unit of each drive
with the body present (the stage-present FRFs of the actuators and of the
primary). Given the drives u that the controller played and the reference x,
the mics' phasors at f0 are predicted,

    P_m = C(f0) T_m,act u + D(f0) g T_m,prim x      (primary driven by anc-audio, g its level)
    P_m = C(f0) T_m,act u + T_m,prim x              (a reference input: T_prim is against it)

with D the decimation filter's response and C = D I the whole interpolation
and decimation chain, and compared with what they measure, every window of
``controller.LOCKIN_S`` of audio (phasors from the block kernel's lock-in
sums, which it snapshots at the end of each window: ``Watch.snapshots``, so
the comparison's time is the audio's however late the main thread looks).
The mismatch of a group of mics (inner, outer) is
``20 log10 ||M - P|| / ||P||``; a healthy run stays far below
MISMATCH_WARN_DB (the calibration's and the mics' noise), a rig that no
longer matches its calibration (the body moved or removed, the air warmer,
a mic moved) goes above it, and the pattern
tells the likely cause: every mic at its predicted level with its phase
shifted the same way is the speed of sound (the air's temperature: every
path's delay scales with it); a mismatch carried by a few mics is those
mics, or the body near them, moved.

Over a broadband reference's band the kernel predicts every mic in the time
domain instead: y_m = sum over the sources of h_ms * s, the sources the
actuators' drives as played and the reference, h_ms FIRs at the control rate
fitted over the band to the same FRFs (through the same chain; the primary's
times its level when anc-audio drives it) with their bulk delays
(:func:`prediction_firs`). A window's mismatch is then the energy of the
residual y - y_pred over that of y_pred, both through the control band's
band-pass (outside it the FIRs are not fitted, and a reference input's primary
may play there), 10 log10 of sum |r|^2 / sum |y_pred|^2 (the tonal mismatch
is this over the phasors). Predicting in the time domain
leaves out what a window's spectra cannot: the responses that cross the
window's edges (compared through the kernel's lock-in at frequencies across
the band, the mismatch of a healthy run on paper-config3-broadband did not go
below -19 dB; predicted, it is at the FIRs' fit error). The pattern of a
broadband mismatch is read from its energy per mic (a few mics); a change of the
speed of sound, which only the phases at f0 tell, is named with the other
changes of the field.

"""

from collections import deque

import numpy as np

from ..calibration import fit
from ..dsp.fir import response
from ..dsp.multirate import control_lowpass
from .evaluate import energy_db

PREDICT_TAPS = 64  # per path, after its bulk delay (fit error in band ~1 % of the path's peak on config3-broadband)
PREDICT_BUDGET = 2_000_000  # multiply-adds per control sample the callback may spend predicting the mics

HISTORY_ROWS = 8192  # the latest comparisons kept (an hour of 0.5 s windows); the log is written as the run goes
MISMATCH_WARN_DB = -20.0  # a group's mismatch above this warns (healthy runs here: -50 to -65 dB)
CLEAR_DB = 3.0  # a warning ends when the mismatch is this far back under the threshold
XRUN_MARGIN_S = 0.1  # a window starting this soon after an xrun is left out too
SAME_LEVEL_DB = 1.5  # every mic within this of its predicted level ...
SAME_SHIFT = 0.5  # ... and its phase shifted the same way (spread at most half the mean): the speed of sound
FEW_MICS = 0.6  # the three worst mics carry this much of the mismatch's energy: those mics (or the body) moved


class Health:
    """Predicted against measured mics, per window (phasors at f0, or the band's residual energy); warnings
    with their likely cause.

    Parameters
    ----------
    controller : Controller
        With the lock-in at f0 (tonal) or a prediction (broadband: its ``predict``, :func:`prediction_firs`).
    calibration : Calibration
    """

    def __init__(self, controller, calibration):
        ctl = self.ctl = controller
        n_i, m_o, A = ctl.counts
        self.mics = n_i + m_o
        has_present = "present" in calibration.stages
        if ctl.broadband:
            self.available = has_present and ctl.watch.pred.window > 0
        else:  # (an internal reference: nothing relates the mics to the primary to predict its part)
            self.available = has_present and len(ctl.lockin_hz) > 0 and not ctl.tracked
        # (time_s, inner_mismatch_db, outer_mismatch_db) of the latest comparisons (the log's columns read them as
        # the run goes), and over every one the count and the worst: a run of any length in bounded memory
        self.history = deque(maxlen=HISTORY_ROWS)
        self.compared = 0
        self.worst = np.full(2, np.nan)
        self.warnings = []
        self.skipped = 0  # windows left out for an xrun in them
        self.skipped_for_reference = 0  # ... for a faulty reference input
        self._open = {}
        self._seen = 0  # snapshots compared so far
        self._previous = None  # the last snapshot compared (its control sample, its sums)
        if not self.available or ctl.broadband:
            return
        present = calibration.stages["present"]
        fs = ctl.fs_hz
        idx = [int(np.argmin(np.abs(calibration.frequencies - f))) for f in ctl.lockin_hz]
        f = calibration.frequencies[idx]
        if np.max(np.abs(f - ctl.lockin_hz)) > 1e-6:
            raise ValueError(f"lock-in at {ctl.lockin_hz} Hz: not frequencies of the calibration")
        T = present.frf[idx]  # (W, mics, sources): the actuators, then the primary
        D = response(control_lowpass(fs, ctl.rate_hz), f, fs)
        self.C = fit.chain_response(f, fs, ctl.rate_hz)
        self.T_act, self.T_prim = T[:, :, :A], T[:, :, -1]
        if not ctl.generated:  # against the reference input (an acoustic reference's: its feedback removed)
            self.T_prim = calibration.primary_per_reference("present", idx)
            self.prim_gain = np.ones(len(f))
        else:  # the tone is played at the device rate, not through the interpolator
            self.prim_gain = D * ctl.primary_level

    def phasors(self, a, b):
        """Measured and predicted mic phasors (W frequencies x mics) between two snapshots (tonal)."""
        n = b[0] - a[0]
        d = b[1] - a[1]
        z = (d[:, 0::2] + 1j * d[:, 1::2]).T * (2.0 / n)  # (W, inputs + A + 1)
        n_in, A = len(self.ctl.in_cols), self.ctl.counts[2]
        M, U, X = z[:, :self.mics], z[:, n_in:n_in + A], z[:, n_in + A]
        P = self.C[:, None] * np.einsum("wma,wa->wm", self.T_act, U) + (self.prim_gain * X)[:, None] * self.T_prim
        return M, P

    def energies(self, a, b):
        """Per mic, between two snapshots: the energy of the residual (measured less predicted) and of the
        prediction, and the phasors (M, P) they come from (None over a broadband band)."""
        if self.ctl.broadband:
            d = b[2] - a[2]
            return d[:, 0], d[:, 1], None
        M, P = self.phasors(a, b)
        return np.sum(np.abs(M - P) ** 2, axis=0), np.sum(np.abs(P) ** 2, axis=0), (M, P)

    def poll(self, exclude=()):
        """Compare every window the kernel has finished since the last call (main thread), leaving out
        the inputs `exclude` (positions in the controller's inputs: those with a fault now). Returns the new
        warnings."""
        if not self.available:
            return []
        w = self.ctl.watch
        taken, ring, window = int(w.taken[0]), w.snapshots.shape[0], self.ctl.settings.lockin_samples
        new = []
        for i in range(max(self._seen, taken - ring + 1), taken):
            snap = ((i + 1) * window, w.snapshots[i % ring].copy(), w.pred.snapshots[i % ring].copy())
            if self._previous is not None and self._previous[0] == i * window:  # consecutive: one window
                new += self._compare(self._previous, snap, exclude)
            self._previous = snap
        self._seen = taken
        return new

    def _xrun_in(self, a, b):
        """True when an xrun fell in the window of control samples [a, b), or just before it (its samples
        then are not what was played and recorded XRUN_MARGIN_S apart)."""
        from .slots import LOG_XRUN

        ctl = self.ctl
        per_block = ctl.block_s * ctl.rate_hz
        lo = max(int((a - XRUN_MARGIN_S * ctl.rate_hz) // per_block), 0, ctl.block - ctl.log.shape[0])
        hi = min(int(b // per_block) + 1, ctl.block)
        return hi > lo and bool(np.any(ctl.log_rows(lo, hi)[0][:, LOG_XRUN]))

    def _compare(self, a, b, exclude):
        if self._xrun_in(a[0], b[0]):
            self.skipped += 1
            return []
        if any(i >= self.mics for i in exclude):  # the reference faulty: nothing predicts the primary's part
            self.skipped_for_reference += 1
            return []
        err, power, phasors = self.energies(a, b)
        keep = np.ones(self.mics, bool)
        keep[[i for i in exclude if i < self.mics]] = False
        t = b[0] / self.ctl.rate_hz
        n_i = self.ctl.counts[0]
        inner, outer = keep.copy(), keep.copy()
        inner[n_i:], outer[:n_i] = False, False
        db = [float(energy_db(err[g].sum(), power[g].sum())) if g.any() else np.nan for g in (inner, outer)]
        self.history.append((t, *db))
        self.compared += 1
        self.worst = np.fmax(self.worst, db)
        new = []
        for group, value in zip(("inner", "outer"), db):
            w = self._open.get(group)
            if w is None and value > MISMATCH_WARN_DB:  # (NaN: no mic of the group left, nothing to say)
                kept = None if phasors is None else tuple(z[:, keep] for z in phasors)
                w = {"time_s": round(float(t), 3), "group": group, "mismatch_db": round(value, 1),
                     "cause": self.cause(err[keep], np.flatnonzero(keep), kept), "until_s": None}
                self._open[group] = w
                self.warnings.append(w)
                new.append(w)
            elif w is not None:
                w["mismatch_db"] = round(max(w["mismatch_db"], value), 1)
                if not value >= MISMATCH_WARN_DB - CLEAR_DB:
                    w["until_s"] = round(float(t), 3)
                    del self._open[group]
        return new

    def cause(self, err, mics, phasors=None):
        """The likely cause, from the pattern of the mismatch over the `mics` compared: `err` their residual
        energies; `phasors` (M, P: frequencies x mics, or one frequency's mics) where the phases are known."""
        if phasors is not None:
            M, P = (np.atleast_2d(z) for z in phasors)
            ratio = M / np.where(P == 0, 1, P)
            level_db = 20 * np.log10(np.maximum(np.abs(ratio), 1e-300))
            phase = np.angle(ratio)
            if (np.max(np.abs(level_db)) <= SAME_LEVEL_DB and (np.all(phase > 0) or np.all(phase < 0))
                    and np.std(phase) <= SAME_SHIFT * abs(np.mean(phase))):
                way = "warmer" if np.mean(phase) > 0 else "colder"  # earlier arrivals: a faster sound, warmer air
                return (f"every mic at its level, its phase shifted the same way ({np.min(phase):+.2f} to "
                        f"{np.max(phase):+.2f} rad): the speed of sound changed (the air {way}); calibrate again")
        err = np.asarray(err, float)
        worst = np.argsort(err)[::-1][:3]
        if len(err) >= 9 and err[worst].sum() >= FEW_MICS * err.sum():  # (of fewer mics, three are not a few)
            names = ", ".join(self.ctl.input_name(int(mics[m])) for m in sorted(worst))
            return f"a few mics carry it ({names}): they, or the body near them, moved"
        if phasors is None:
            return ("the field at every mic changed: the body moved or removed, the primary changed, or the air's "
                    "temperature")
        return "the field at every mic changed: the body moved or removed, or the primary changed"

    def open(self):
        """The warnings that last now."""
        return list(self._open.values())

    def summary(self):
        """The JSON's ``health``: the worst mismatch per group over the run's comparisons, and the warnings."""
        if not self.available:
            return None
        last = self.history[-1][1:] if self.history else (np.nan, np.nan)
        return {"inner_mismatch_db": _num(last[0]), "outer_mismatch_db": _num(last[1]),
                "inner_mismatch_max_db": _num(self.worst[0]), "outer_mismatch_max_db": _num(self.worst[1]),
                "windows": self.compared, "windows_skipped_for_xruns": self.skipped,
                "windows_skipped_for_the_reference": self.skipped_for_reference, "warnings": self.warnings}

    def at(self, times_s):
        """The latest comparison at each time (for the log's columns); NaN before the first."""
        out = np.full((len(times_s), 2), np.nan)
        if not self.history:
            return out
        h = np.array(self.history)
        idx = np.searchsorted(h[:, 0], times_s, side="right") - 1
        ok = idx >= 0
        out[ok] = h[idx[ok], 1:]
        return out


def mismatch_db(M, P):
    """20 log10 of ||M - P|| / ||P||: how far the measured phasors are from the predicted ones."""
    return float(energy_db(np.sum(np.abs(M - P) ** 2), np.sum(np.abs(P) ** 2)))


def _num(v):
    return None if not np.isfinite(v) else round(float(v), 2)


def warning_line(name, w):
    """One line for a health warning."""
    off = 10 ** (w["mismatch_db"] / 20)
    off = f"{off:.0%}" if off < 10 else f"{off:.3g} times their level"
    return (f"{name}: warning at {w['time_s']:.1f} s: the {w['group']} mics read {off} "
            f"off what the calibration predicts (mismatch {w['mismatch_db']:+.1f} dB, warned above "
            f"{MISMATCH_WARN_DB:g}): the rig no longer matches it; likely cause: {w['cause']}")


def lockin_frequencies(calibration):
    """The frequencies a run's health compares at: f0, or each of several tones (none for a broadband
    reference)."""
    from ..calibration.paths import tones

    if calibration.control_band() is not None:
        return []
    f = calibration.frequencies
    return [float(f[int(np.argmin(np.abs(f - t)))]) for t in tones(calibration.rig)]


def prediction_firs(calibration, rig):
    """The kernel's prediction of every inner and outer mic over a broadband reference's band, from the
    stage-present FRFs: a Fir (mics x A + 1) at the control rate from each actuator's drive (through the
    interpolation and decimation) and from the reference (the generated drive: through the chain, times the
    primary's level; a reference input: its FRF is against that input, which is decimated like the mics).
    None for a tonal reference, without a present stage, or where the prediction would cost the callback more
    than PREDICT_BUDGET multiply-adds per control sample."""
    if calibration.control_band() is None or "present" not in calibration.stages:
        return None
    ctl, ch = rig.control, rig.channels
    n_i, m_o, A = len(ch.inner), len(ch.outer), len(ch.actuators)
    if (n_i + m_o) * (A + 1) * PREDICT_TAPS > PREDICT_BUDGET:
        return None
    f = calibration.frequencies
    T = calibration.stages["present"].frf[:, :n_i + m_o, :].copy()  # (F, mics, A + 1)
    C = fit.chain_response(f, rig.device.samplerate_hz, ctl.rate_hz)
    T[:, :, :A] *= C[:, None, None]
    if ch.primary is not None:
        T[:, :, A] *= C[:, None] * ctl.primary_level
    return fit.broadband_fir(f, T, ctl.rate_hz, band_lo=calibration.rig["calibration"]["band_hz"][0],
                             taps=PREDICT_TAPS)
