"""The real-time controller: built from a calibration, run in the stream callback (docs/design.md sections 6, 7).

:class:`Controller` turns the calibration's FIRs into the dense, lag-first
arrays of :mod:`anc_audio.control.kernels`, preallocates every buffer,
compiles and warms the kernel up, and offers :meth:`Controller.callback`, which
makes one call into :func:`~anc_audio.control.kernels.process_block` per block.
The main thread steers it (:meth:`start_control`, :meth:`stop`) through single
slots of a state array, and reads what the kernel left: the per-block log, the
recorded control-rate signals and the callback's timings.
"""

import time

import numpy as np

from ..dsp import FADE_S  # noqa: F401 - the fade-out on divergence or stop
from ..dsp.fir import response
from ..dsp.multirate import Decimator, Interpolator, control_lowpass
from ..errors import ControlError
from ..xrun import is_xrun
from . import kernels
from .felms import Felms, Tonewise, band_preconditioner, reference_equaliser, tonal_preconditioner, tone_targets
from .kernels import (ADAPTING, ALPHA, BASELINE, BLOCKS, DIVERGED, FROZEN, GAIN, GAMMA, HOLD, HOLD_CAUSE, HOLD_INPUT,
                      INPUT_SLOTS, LEVEL, LOG_FIELDS, LOG_PEAK, MODE, OFF, RAMPING, REASON, STATE_SLOTS, STOPPED)

MODES = {OFF: "off", RAMPING: "ramping", ADAPTING: "adapting", FROZEN: "frozen", DIVERGED: "diverged",
         STOPPED: "stopped"}
REASONS = {kernels.NO_REASON: "", kernels.REASON_NAN: "NaN or Inf in the signals or the filters",
           kernels.REASON_NORM: "control filter norm beyond its bound",
           kernels.REASON_ERROR: "estimated error rose far above its level before control"}
ERROR_RISE = 4.0  # diverged when the smoothed |e|^2 exceeds this many times its level before control
XRUN_FREEZE_S = 0.1  # adaptation frozen this long after an xrun, or after a fault of an inner mic or the reference
CLIP_LEVEL = 0.99  # an input sample this near full scale (-0.09 dB FS) counts as clipped
FLAT_S = 0.1  # the same sample repeated this long: the input is flat (dead at zero, else stuck)
LOW_S = 0.2  # every block this long below its floor (DEAD_DB under its expected level): the input is dead
CLIP_GAP_S = 0.5  # a clipping ends after this long without a clipped sample
LOCKIN_S, LOCKIN_SNAPSHOTS = 0.5, 256  # the lock-in windows at f0 (the calibration's health), and how many kept
HELD_BY = {kernels.HELD_CLIPPING: "{} clips", kernels.HELD_FLAT: "{} is flat (dead or stuck)",
           kernels.HELD_LOW: "{} reads far below its expected level (dead)"}
SMOOTHING_S = 0.2  # time constant of the smoothed |e|^2
AUTO_MU = 0.1  # step: auto, a fraction of the stability limit of the delayed update
STEP_LIMITS = 10.0  # a fixed step above this many times that limit is refused (the watchdog would cut it at once)
PRECONDITION_DELTA = 1e-4  # modes of H(f0) weaker than this (in gain s^2 relative to the strongest) left alone
RETRY_SCALES = (10.0, 100.0)  # after a divergence of the preconditioned FELMS (step auto): delta times these
RETRY_LEVEL = 2.0  # ... once the error's smoothed level is back within this factor of its level before control
BAND_DELTA = 1e-3  # broadband: (H^H H + delta I)^-1 with delta this times the band's largest s^2
EQUALISE_EPS = 1e-2  # broadband: the reference's equaliser (R_xx + eps lambda_max I)^-1
NOISE_RMS = 0.25  # of the generated broadband reference (full scale 1: peaks beyond 4 sigma are clipped)
NOISE_TAPS = 129  # of its band-pass at the control rate
TRACK_S = 0.1  # an internal reference: the time constant of its frequency-locked loop
TRACK_LOWPASS_HZ = 25.0  # ... the corner of its basebands' two one-pole low-passes (at least twice the band)
TRACK_MARGIN_HZ = 5.0  # ... how far beyond control.track_hz its frequency may go


def dense(fir):
    """A Fir (R x S paths, bulk delays) as a dense lag-first array (L, R, S)."""
    L = int((fir.delay + fir.taps.shape[-1]).max())
    out = np.zeros((L,) + fir.delay.shape)
    for r, s in np.ndindex(fir.delay.shape):
        d = fir.delay[r, s]
        out[d:d + fir.taps.shape[-1], r, s] = fir.taps[r, s]
    return out


def compose(G, H_p, H_i):
    """H = G * H_p + H_i as lag-first FIRs: the path from the actuators to the estimate e."""
    L = max(G.shape[0] + H_p.shape[0] - 1, H_i.shape[0])
    H = np.zeros((L,) + H_i.shape[1:])
    for a in range(G.shape[0]):
        for b in range(H_p.shape[0]):
            H[a + b] += G[a] @ H_p[b]
    H[: H_i.shape[0]] += H_i
    return H


def paths(calibration, firs=None):
    """The calibration's FIRs (or `firs`, a dict like its own) as the controller's lag-first arrays: G, H_i
    and H = G * H_p + H_i; and F, the loudspeakers' feedback into an acoustic reference's mic (its Fir, 1 x A),
    where the calibration measured it."""
    firs = calibration.firs if firs is None else firs
    G, H_i = dense(firs["G"]), dense(firs["H_i"])
    out = {"G": G, "H_i": H_i, "H": compose(G, dense(firs["H_p"]), H_i)}
    if "F" in firs:
        out["F"] = firs["F"]
    return out


def track_band_hz(f0, track_hz):
    """Where an internal reference's loop may take the tone: f0 +- (track_hz + TRACK_MARGIN_HZ)."""
    span = track_hz + TRACK_MARGIN_HZ
    return max(f0 - span, 0.0), f0 + span


def tracker(f0, track_hz, rate_hz, inner):
    """A frequency-locked loop (kernels.Tracker) on `inner` mics at control rate `rate_hz`, from f0: its
    proportional gain for a time constant TRACK_S, its integral critically damped (k1^2 / 4), its basebands'
    low-pass at TRACK_LOWPASS_HZ (or twice the band), its frequency kept within :func:`track_band_hz`."""
    state = np.zeros(kernels.TRACKER_SLOTS)
    state[kernels.TR_OMEGA] = 2 * np.pi * f0 / rate_hz
    k1 = 1.0 / (TRACK_S * rate_hz)
    corner = max(TRACK_LOWPASS_HZ, 2 * track_hz)
    lo, hi = (2 * np.pi * f / rate_hz for f in track_band_hz(f0, track_hz))
    gains = np.array([k1, k1 * k1 / 4, np.exp(-2 * np.pi * corner / rate_hz), lo, min(hi, np.pi)])
    return kernels.Tracker(state, np.zeros((inner, 6)), gains)


def noise_filter(band_hz, rate_hz, rms=NOISE_RMS, taps=NOISE_TAPS):
    """Band-pass FIR at the control rate that turns unit white noise into the broadband drive (`rms`; None:
    the filter of unit gain in the band, for the health's comparison over it)."""
    from scipy.signal import firwin

    h = firwin(taps, band_hz, pass_zero=False, fs=rate_hz, window=("kaiser", 8.0))
    return h if rms is None else h * (rms / np.sqrt(np.sum(h**2)))


class Controller:
    """FELMS with the scattered-error estimator, safety beside it.

    Parameters
    ----------
    rig : Rig
    paths : dict
        ``G``, ``H_i``, ``H``: lag-first FIRs at the control rate (see :func:`paths`; the calibration
        from :func:`anc_audio.calibration.store.load`, so that it matches the rig).
    blocksize : int
        Frames per callback.
    record_s : float
        How many seconds of the per-block log and of the control-rate signals the rings hold (the whole run
        for a short one; for a long one, enough that the main thread drains the log and keeps the evaluation's
        windows in time: :meth:`retain`, :meth:`log_rows`).
    step : float or 'auto', optional
        Default: the rig's ``control.step``.
    band_hz : (float, float), optional
        Band of the generated broadband drive and of the evaluation; default: the rig's ``control.band_hz``.
    seed : int
        Of the broadband drive.
    lockin_hz : sequence of float, optional
        Frequencies of the kernel's lock-in sums (the calibration's health); default f0.
    predict : Fir, optional
        From every actuator's drive and the reference to every inner and outer mic (mics x A + 1) at the
        control rate, through the whole chain: the kernel predicts the mics with it (the calibration's health
        over a broadband band, :func:`anc_audio.control.health.prediction_firs`); default none.
    """

    def __init__(self, rig, paths, blocksize, record_s=120.0, step=None, band_hz=None, seed=1, lockin_hz=None,
                 predict=None):
        ch, ctl = rig.channels, rig.control
        self.rig = rig
        self.fs_hz = rig.device.samplerate_hz
        self.rate_hz = ctl.rate_hz
        self.factor = int(round(self.fs_hz / self.rate_hz))
        self.blocksize = int(blocksize)
        n_i, m_o, A = len(ch.inner), len(ch.outer), len(ch.actuators)
        self.counts = (n_i, m_o, A)
        self.G, self.H_i, self.H = paths["G"], paths["H_i"], paths["H"]
        if self.G.shape[1:] != (m_o, n_i) or self.H_i.shape[1:] != (m_o, A) or self.H.shape[1:] != (m_o, A):
            raise ControlError(f"{rig.path}: the paths ({self.G.shape[1:]}, {self.H_i.shape[1:]}) do not match "
                               f"the rig's {n_i} inner, {m_o} outer mics and {A} actuators")
        K, R = ctl.taps, 1
        k_max = self.blocksize // self.factor + 2  # the most control samples of a block
        self.k_max = k_max
        self.broadband = ctl.reference == "broadband"
        self.algorithm = ctl.algorithm if ctl.algorithm != "auto" else "preconditioned"
        self.delta_scale = 1.0  # of the preconditioner's delta: raised by retry()
        self.tone_shares = None  # several tones: each one's share of the reference's power (None: equal shares)
        self.retries = []  # (block, the delta scale after it) of each retry
        self.suspended = None  # why control is held, the loudspeakers faded (suspend), or None
        self._kept = {}  # (start, stop) -> control-rate signals kept out of the ring (retain)
        self.started = False  # control started (start_control ran)
        self.H_f0 = response(self.H, ctl.frequency_hz, self.rate_hz)
        self.band_hz = tuple(float(b) for b in (band_hz or ctl.band_hz))
        self.felms = Felms(self.G, self.H_i, self.H, K, R, update=ctl.update, max_rows=k_max,
                           precision=ctl.precision, precondition=self.preconditioner())
        # the reference: generated with the primary's drive, else read from the reference input (an acoustic
        # reference's mic even where anc-audio plays the primary)
        self.acoustic = ctl.source == "acoustic"
        self.tracked = ctl.source == "internal"  # no reference: synthesised at the frequency the inner mics hear
        self.generated = ch.primary is not None and ctl.source == "electric"
        cols = list(ch.inner) + list(ch.outer) + ([] if self.generated or self.tracked else [ch.reference])
        self.in_cols = np.array(cols, np.int64) - 1
        self.act_cols = np.array(ch.actuators, np.int64) - 1
        self.primary_col = -1 if ch.primary is None else ch.primary - 1
        if self.tracked:
            self.ref_col = kernels.REF_TRACK
        elif not self.generated:
            self.ref_col = n_i + m_o
        else:
            self.ref_col = kernels.REF_NOISE if self.broadband else kernels.REF_TONE
        self.primary_level = ctl.primary_level
        # the broadband drive: white noise through a band-pass at the control rate
        self.noise_h = noise_filter(self.band_hz, self.rate_hz) if self.broadband else np.zeros(1)
        rng = np.array([np.random.SeedSequence(seed).generate_state(1, np.uint64)[0] | np.uint64(1), 0], np.uint64)
        self.tones = np.asarray(ctl.frequencies, float)
        self.noise = kernels.Noise(self.noise_h, np.zeros(2 * len(self.noise_h)), rng, self.tones)
        # preconditioned broadband: the reference's eigenmodes equalised too (the generated noise's from its
        # filter; a reference input's measured before control)
        self.equalised = self.broadband and self.algorithm == "preconditioned"
        if self.equalised and self.generated:
            self.felms.equalise(reference_equaliser(np.correlate(self.noise_h, self.noise_h, "full")[
                len(self.noise_h) - 1:], K, EQUALISE_EPS))
        self.feedback = self._feedback(paths.get("F") if self.acoustic else None)
        self.tracker = self._tracker()
        # multirate front-end, with the calibration's own chain: the dsp classes hold the state, the block
        # kernel calls their kernels on it; the interpolator's last channel carries the broadband drive
        h = control_lowpass(self.fs_hz, self.rate_hz)
        self.decimator = Decimator(h, self.factor, self.in_cols, self.blocksize)
        self.interpolator = Interpolator(h, self.factor, A + 1, self.blocksize)
        self.signals = kernels.Signals(np.zeros((k_max, R)), np.zeros((k_max, A + 1)), np.zeros((k_max, m_o)))
        # steering and safety
        f0 = ctl.frequency_hz
        self.auto = (step or ctl.step) == "auto"
        self._x_power = None  # the reference input's power, once measured (for the auto step)
        self.alpha = self.auto_step() if self.auto else float(step or ctl.step)
        if not self.auto:
            limit = self.auto_step() / AUTO_MU  # the delayed update's stability limit, estimated
            if self.alpha > STEP_LIMITS * limit:
                raise ControlError(f"step {self.alpha:g} is {self.alpha / limit:.3g} x the loop's stability limit "
                                   f"({limit:.3g}, estimated from the calibrated paths): it would only diverge; "
                                   f"give at most {STEP_LIMITS:g} x it, or step auto ({self.auto_step():.3g})")
        self.gamma = 1.0 - self.alpha * ctl.leakage
        x_peak = self.primary_level if self.generated else 1.0 if self.tracked else 0.1
        w_max = 10 * rig.safety.output_limit * np.sqrt(A * K) / x_peak
        self.settings = kernels.Settings(
            rate_hz=float(self.rate_hz), ramp_s=float(max(rig.safety.ramp_s, 1e-3)),
            fade_s=float(FADE_S), w_max=float(w_max), error_rise=float(ERROR_RISE),
            output_limit=float(rig.safety.output_limit), smoothing=1.0 / (SMOOTHING_S * self.rate_hz),
            hold_samples=float(XRUN_FREEZE_S * self.rate_hz), primary_level=float(self.primary_level),
            clip_level=CLIP_LEVEL, flat_frames=FLAT_S * self.fs_hz, low_frames=LOW_S * self.fs_hz,
            clip_gap_frames=CLIP_GAP_S * self.fs_hz,
            lockin_samples=float(max(round(LOCKIN_S * self.rate_hz), 1)))
        # the input watch: every input read, its faults; those of the inner mics and the reference hold adaptation
        n_in = len(self.in_cols)
        inputs = np.zeros((n_in, INPUT_SLOTS))
        inputs[:, kernels.IN_LAST] = np.nan  # (no sample repeats it)
        inputs[:, [kernels.IN_CLIP_FROM, kernels.IN_CLIP_LAST, kernels.IN_LOW_FROM, kernels.IN_OK_FROM]] = -1.0
        freeze = np.zeros(n_in, np.int64)
        freeze[:n_i] = 1
        freeze[n_i + m_o:] = 1
        self.lockin_hz = np.asarray([f0] if lockin_hz is None else lockin_hz, float).reshape(-1)
        W = len(self.lockin_hz)
        self.watch = kernels.Watch(inputs, np.zeros(n_in), freeze, np.zeros((2, n_in), np.float32),
                                   2 * np.pi * self.lockin_hz / self.rate_hz, np.zeros((n_in + A + 1, 2 * W)),
                                   np.zeros((LOCKIN_SNAPSHOTS, n_in + A + 1, 2 * W)), np.zeros(1, np.int64),
                                   self._prediction(predict))
        self.fs = np.zeros(STATE_SLOTS)  # the state the main thread steers (slots kernels.MODE ...)
        self.fs[ALPHA], self.fs[GAMMA] = self.alpha, self.gamma
        n_blocks = int(record_s * self.fs_hz / self.blocksize) + 2
        self.log = np.zeros((n_blocks, len(LOG_FIELDS)))
        self.callback_s = np.zeros(n_blocks)
        self.rec = np.zeros((int(record_s * self.rate_hz) + k_max, 2 * m_o + 1))
        self.rec_pos = np.zeros(1, np.int64)
        self.peaks = np.zeros(len(self.act_cols))  # each actuator's peak output in the last block
        self.xruns = 0
        # the kernel's stage arguments after the block's own (indata, outdata, xrun), gathered once
        self.ports = kernels.Ports(self.in_cols, self.act_cols, int(self.primary_col), int(self.ref_col), n_i, m_o)
        self._args = (self.ports, self.watch, self.decimator.kernel_state(),
                      kernels.Reference(self.noise, self.feedback, self.tracker), self.felms.arrays,
                      kernels.Steering(self.fs, self.settings), self.interpolator.kernel_state(), self.signals,
                      kernels.Record(self.log, self.rec, self.rec_pos, self.peaks))
        indata = np.zeros((self.blocksize, rig.device.inputs), np.float32)
        self._kernel = kernels.entry_point(kernels.process_block, indata, indata, 0, *self._args)
        self._warm_up()

    def _feedback(self, fir):
        """The kernel's Feedback from `fir` (1 x A, the calibration's F; None: empty, nothing removed)."""
        A = self.counts[2]
        if fir is None:
            if self.acoustic:
                raise ControlError(f"{self.rig.path}: control.reference is acoustic, but the calibration has no "
                                   "paths from the loudspeakers to the reference mic: calibrate again")
            return kernels.Feedback(np.zeros(0, np.int64), np.zeros((0, 0)), np.zeros((0, 2)), np.zeros(1, np.int64))
        delay, taps = np.asarray(fir.delay, np.int64).reshape(-1), np.asarray(fir.taps, float).reshape(A, -1)
        if delay.shape != (A,) or abs(fir.rate_hz - self.rate_hz) > 1e-9:
            raise ControlError(f"{self.rig.path}: the feedback paths ({delay.shape} at {fir.rate_hz:g} Hz) do not "
                               f"match the rig's {A} actuators at {self.rate_hz:g} Hz")
        block = -(-self.blocksize // self.factor)  # the most control samples of a block
        if delay.min() < block:
            a = int(np.argmin(delay))
            raise ControlError(f"{self.rig.path}: actuator {a + 1}'s feedback into the reference mic starts "
                               f"{delay[a]} control samples after its drive, within a block ({block}): it cannot be "
                               "removed in time; calibrate again with this block size")
        L = int(delay.max()) + taps.shape[1]
        return kernels.Feedback(np.ascontiguousarray(delay), np.ascontiguousarray(taps), np.zeros((A, 2 * L)),
                                np.zeros(1, np.int64))

    def _tracker(self):
        """The kernel's Tracker: an internal reference's frequency-locked loop (empty otherwise)."""
        if not self.tracked:
            return kernels.Tracker(np.zeros(kernels.TRACKER_SLOTS), np.zeros((0, 6)), np.zeros(5))
        ctl = self.rig.control
        return tracker(ctl.frequency_hz, ctl.track_hz, self.rate_hz, self.counts[0])

    @property
    def evaluation_band_hz(self):
        """The band whose power the evaluation reads: the broadband reference's, or the band a tracked tone may
        move in (its margin included); None for a lock-in at the tones."""
        if self.broadband:
            return self.band_hz
        if self.tracked:
            return track_band_hz(self.rig.control.frequency_hz, self.rig.control.track_hz)
        return None

    @property
    def tracked_hz(self):
        """The frequency an internal reference's loop follows now (Hz); None for another reference."""
        return float(self.tracker.state[kernels.TR_OMEGA] * self.rate_hz / (2 * np.pi)) if self.tracked else None

    def _prediction(self, fir):
        """The kernel's Prediction from `fir` (None: empty, nothing predicted)."""
        n_i, m_o, A = self.counts
        if fir is None:
            delay, taps = np.zeros((0, A + 1), np.int64), np.zeros((0, A + 1, 0))
        else:
            delay, taps = np.asarray(fir.delay, np.int64), np.asarray(fir.taps, float)
            if delay.shape != (n_i + m_o, A + 1) or abs(fir.rate_hz - self.rate_hz) > 1e-9:
                raise ControlError(f"{self.rig.path}: the prediction's FIRs ({delay.shape} at {fir.rate_hz:g} Hz) "
                                   f"do not match the rig's {n_i + m_o} mics and {A} actuators + reference at "
                                   f"{self.rate_hz:g} Hz")
        band = noise_filter(self.band_hz, self.rate_hz, rms=None) if fir is not None else np.zeros(0)
        return kernels.prediction(delay, taps, band, self.k_max, LOCKIN_SNAPSHOTS)

    @property
    def W(self):
        """The control filters, lag first (K, A, R)."""
        return self.felms.W

    # ------------------------------------------------------------ the step
    def preconditioner(self, H=None):
        """(P, D) of the preconditioned FELMS for the path H to the estimate (lag-first; default the current
        one): at f0 for a tonal reference, over the band for broadband; None for the plain FELMS."""
        if self.algorithm != "preconditioned":
            return None
        H = self.H if H is None else H
        if self.broadband:
            f = np.linspace(*self.band_hz, 64)
            s_max = max(np.linalg.svd(response(H, fi, self.rate_hz), compute_uv=False)[0] for fi in f)
            return band_preconditioner(H, self.band_hz, self.rate_hz, self.delta_scale * BAND_DELTA * s_max**2)
        H_t = np.stack([response(H, f, self.rate_hz) for f in self.rig.control.frequencies])
        s_max = max(np.linalg.svd(h, compute_uv=False)[0] for h in H_t)
        w = 2 * np.pi * np.asarray(self.rig.control.frequencies) / self.rate_hz
        if len(w) > 1:  # several tones: at each update, tone by tone (no filter, no delay), each at its own power
            shares = np.full(len(w), 1.0 / len(w)) if self.tone_shares is None else self.tone_shares
            targets = tone_targets(H_t, self.delta_scale * PRECONDITION_DELTA * s_max**2) / shares[:, None, None]
            return Tonewise(targets, w)
        return tonal_preconditioner(H_t, w, self.delta_scale * PRECONDITION_DELTA * s_max**2)

    def auto_step(self, x_power=None):
        """A stable, fast step from the calibrated H, normalised by the reference's power.

        The update is a gradient step on |e|^2 delayed by the FIR length J of H
        (and by the update block): its fastest mode, of gain alpha lambda per
        sample, is kept at a fraction AUTO_MU of pi / (2 J + 1), where a loop
        delayed by J samples stops being stable. lambda = s_max^2 times the
        largest eigenvalue of the reference's K x K autocorrelation: K P_x / 2
        for a tone, with s_max the largest singular value of H at f0; for
        band-limited noise the peak of its spectral density, P_x over the
        band's fraction of the control band, with s_max the largest over the
        band. P_x is the mean square of the reference: that of the generated
        tone or noise; measured before control for a reference input (until
        then, that of a tone at `control.primary_level`). Preconditioned, every
        mode of H kept has the gain 1 instead of s^2, and the preconditioner's
        second tap adds a sample of delay; for broadband, with the reference
        equalised too, every mode's gain is at most 1 whatever the reference's
        power.
        """
        J = self.H.shape[0] + self.rig.control.update - 1
        K = self.rig.control.taps
        if x_power is None:
            x_power = self.reference_power()
        if self.algorithm == "preconditioned" and self.broadband:
            J += self.felms.delay
            if self.felms.ist[kernels.EQUALISE]:  # every mode's gain at most 1
                return float(AUTO_MU * (np.pi / (2 * J + 1)))
            return float(AUTO_MU * (np.pi / (2 * J + 1)) / (x_power * (self.rate_hz / 2) /
                                                             (self.band_hz[1] - self.band_hz[0])))
        if self.algorithm == "preconditioned":  # its taps after the first delay the gradient (one tone: 1)
            J += self.felms.arrays.P.shape[0] - 1
            return float(AUTO_MU * (np.pi / (2 * J + 1)) / (0.5 * K * x_power))
        if self.broadband:
            f = np.linspace(*self.band_hz, 64)
            s_max = max(np.linalg.svd(response(self.H, fi, self.rate_hz), compute_uv=False)[0] for fi in f)
            lam = s_max**2 * x_power * (self.rate_hz / 2) / (self.band_hz[1] - self.band_hz[0])
        else:  # the strongest mode of H at any tone
            s_max = max(np.linalg.svd(response(self.H, f, self.rate_hz), compute_uv=False)[0]
                        for f in self.rig.control.frequencies)
            lam = s_max**2 * 0.5 * K * x_power
        return float(AUTO_MU * (np.pi / (2 * J + 1)) / lam)

    def reference_power(self):
        """Mean square of the reference: of the generated tone or noise, else of a tone at the primary level
        (until :meth:`start_control` measures the reference input)."""
        tones = len(self.rig.control.frequencies)  # the mean of that many unit sines
        if self.generated:
            return NOISE_RMS**2 if self.broadband else 0.5 / tones
        if self.tracked:  # a unit sine
            return 0.5
        return 0.5 * self.primary_level**2 / tones

    # ---------------------------------------------------------- callback
    def _call(self, indata, outdata, xrun):
        self._kernel(indata, outdata, xrun, *self._args)

    def callback(self, indata, outdata, frames, time_info, status):
        """The stream callback: one call into the compiled block kernel."""
        t0 = time.perf_counter()
        xrun = 1 if is_xrun(status) else 0
        self.xruns += xrun
        block = int(self.fs[BLOCKS])
        self._call(indata, outdata, xrun)
        self.callback_s[block % self.callback_s.shape[0]] = time.perf_counter() - t0  # a ring, as the log

    @property
    def block(self):
        """Blocks run so far."""
        return int(self.fs[BLOCKS])

    def _warm_up(self):
        """Compile and run the kernel once on silence, then forget it (before any stream opens)."""
        saved = [a.copy() for a in self._state_arrays()]
        indata = np.zeros((self.blocksize, self.rig.device.inputs), np.float32)
        outdata = np.zeros((self.blocksize, self.rig.device.outputs), np.float32)
        self._call(indata, outdata, 0)
        for a, b in zip(self._state_arrays(), saved):
            a[...] = b  # also writes every page of the log and the recordings before a stream runs
        self.callback_s.fill(0)  # (np.zeros maps pages lazily: a first write in a callback is a page fault)
        self.rec_pos[0] = 0

    def _state_arrays(self):
        d, i, p = self.decimator.kernel_state(), self.interpolator.kernel_state(), self.watch.pred
        return (d.buf, d.state, d.out, d.work, i.hist, i.state, i.out, i.work, *self.felms.state_arrays(),
                self.noise.ring, self.noise.rng, self.feedback.hist, self.feedback.pos, self.tracker.state,
                self.tracker.lp, self.fs, self.log, self.rec, self.peaks,
                self.watch.inputs, self.watch.lockin,
                self.watch.snapshots, self.watch.taken, p.hist, p.pos, p.rings, p.sums, p.snapshots)

    # ---------------------------------------------------------- steering
    def start_control(self):
        """Take the error level so far as the baseline (and, from a reference input, its equaliser for
        broadband and, with ``step: auto``, its power for the step), then ramp in and adapt."""
        self.fs[BASELINE] = max(self.fs[LEVEL], 1e-30)
        if not self.generated and not self.tracked:
            x = self.recorded()[2].astype(float)
            x = x[len(x) // 5:] if len(x) > 10 else x[:0]
            power = float(np.mean(x**2)) if len(x) else 0.0
            K = self.rig.control.taps
            if self.equalised and power > 0 and len(x) > 10 * K:
                r = np.array([np.dot(x[:len(x) - lag], x[lag:]) for lag in range(K)]) / len(x)
                self.felms.equalise(reference_equaliser(r, K, EQUALISE_EPS))
            if self.auto and power > 0:
                self._x_power = power
                self.set_step(self.auto_step(power))
            if self.felms.ist[kernels.TONEWISE] and power > 0:
                self._share_tones(x)
        self.started = True
        self.fs[MODE] = STOPPED if self.suspended else RAMPING

    def _share_tones(self, x):
        """Each tone's share of the reference input `x`'s power (a lock-in at each tone; at least a tenth of an
        equal share), and the tone-wise preconditioner scaled by its inverse, so that every tone converges as one
        tone alone does at the auto step (normalised by the whole reference's power). Written in place: nothing
        adapts yet."""
        w = 2 * np.pi * np.asarray(self.rig.control.frequencies) / self.rate_hz
        n = np.arange(len(x))
        power = np.abs(np.exp(-1j * np.outer(w, n)) @ x) ** 2
        T = len(w)
        self.tone_shares = np.maximum(power / max(power.sum(), 1e-300), 0.1 / T)
        self.felms.arrays.Pt[...] = self.felms.tonewise_layout(self.preconditioner())[0]

    def can_retry(self):
        """True when the preconditioned FELMS with the auto step diverged because the error rose or W grew
        beyond its bound (not for a NaN), a larger delta is left to try, and the error is back near its level
        before control (W was zeroed, the drives faded out)."""
        return (self.diverged and self.algorithm == "preconditioned" and self.auto
                and int(self.fs[REASON]) in (kernels.REASON_ERROR, kernels.REASON_NORM)
                and len(self.retries) < len(RETRY_SCALES)
                and self.fs[LEVEL] <= RETRY_LEVEL * self.fs[BASELINE])

    def retry(self):
        """Ramp in again with more of the weak modes of H left alone (delta times the next RETRY_SCALES): a
        mode the calibration got wrong (measured here: a random sphere whose modes at 2-3 % of the strongest
        diverged however slowly they adapted, while leaving them alone gave 24 dB). The main thread builds the
        preconditioner; the callback picks it up at its next call; W is zero, the baseline kept."""
        self.delta_scale = RETRY_SCALES[len(self.retries)]
        self.retries.append((self.block, self.delta_scale))
        old = self.felms.arrays
        arrays = self.felms.with_paths(self.G, self.H_i, self.H, self.preconditioner())
        self._args = tuple(arrays if a is old else a for a in self._args)
        self.set_step(self.auto_step(self._x_power))
        fe = self.felms.arrays  # (the kernel does not adapt while diverged: nothing reads these meanwhile)
        fe.WmT[...] = 0.0
        fe.GamT[...] = 0.0
        fe.fh[...] = 0.0  # the preconditioner's history: the diverged gradient's, which would kick W at once
        self.fs[REASON] = kernels.NO_REASON
        self.fs[MODE] = RAMPING

    def swap_paths(self, paths, released=()):
        """Run with new paths (the same shapes: :func:`paths` of a calibration's FIRs) from the next block on.

        The main thread builds the FELMS's path arrays for them; the callback picks them up at its next
        call, between two blocks (one assignment of the argument tuple: atomic for it). The histories, W and
        the state go on. The inputs `released` (positions among the kernel's inputs: inner mics now left out
        of G) no longer hold adaptation when they are faulty. With ``step: auto`` the step follows the new H.
        """
        old = self.felms.arrays
        H_f0 = response(paths["H"], self.rig.control.frequency_hz, self.rate_hz)
        # (with_paths refuses paths of other shapes before anything changes)
        arrays = self.felms.with_paths(paths["G"], paths["H_i"], paths["H"], self.preconditioner(paths["H"]))
        self.G, self.H_i, self.H, self.H_f0 = paths["G"], paths["H_i"], paths["H"], H_f0
        for i in released:
            self.watch.freeze[i] = 0
        self._args = tuple(arrays if a is old else a for a in self._args)
        if self.auto:
            self.set_step(self.auto_step(self._x_power))

    def stop(self):
        """Fade the loudspeakers out (within 50 ms) and stop adapting."""
        self.suspended = None
        if self.fs[MODE] != DIVERGED:
            self.fs[MODE] = STOPPED

    def suspend(self, why):
        """Fade the loudspeakers out and hold adaptation, W kept, because the controller has nothing to work
        from (`why`: no inner mic left to estimate from, the reference dead, the tracked tone lost), until
        :meth:`resume`. Main thread; the callback fades at its next block."""
        self.suspended = why
        if int(self.fs[MODE]) in (RAMPING, ADAPTING, FROZEN):
            self.fs[MODE] = STOPPED

    def resume(self):
        """The cause of :meth:`suspend` is gone: ramp the drives in again from the W kept (once control started)."""
        if self.suspended is None:
            return
        self.suspended = None
        if self.started and int(self.fs[MODE]) == STOPPED:
            self.fs[MODE] = RAMPING

    def set_step(self, alpha):
        """Change the step (and keep the leakage)."""
        self.fs[ALPHA] = alpha
        self.fs[GAMMA] = 1.0 - alpha * self.rig.control.leakage

    @property
    def step(self):
        """The step alpha in use."""
        return float(self.fs[ALPHA])

    @property
    def mode(self):
        """off, ramping, adapting, frozen (adaptation held after an xrun), held (suspended: the loudspeakers
        faded, nothing to work from), diverged or stopped."""
        if self.suspended is not None and int(self.fs[MODE]) in (OFF, STOPPED):
            return "held"
        if int(self.fs[MODE]) == ADAPTING and self.fs[HOLD] > 0.0:
            return "frozen"
        return MODES[int(self.fs[MODE])]

    @property
    def faded(self):
        """True when the output gain is back to zero."""
        return self.fs[GAIN] <= 0.0

    @property
    def silent(self):
        """True once the gain is zero and the last block played nothing (the interpolation filter's tail out)."""
        return self.faded and self.block > 0 and self.log[(self.block - 1) % self.log.shape[0], LOG_PEAK] == 0.0

    @property
    def diverged(self):
        return int(self.fs[MODE]) == DIVERGED

    @property
    def reason(self):
        """Why it diverged, why control is held or adaptation frozen; empty otherwise."""
        if self.mode == "held":
            return self.suspended
        if self.mode == "frozen":
            cause = int(self.fs[HOLD_CAUSE])
            if cause == kernels.HELD_XRUN:
                return f"adaptation held {XRUN_FREEZE_S:g} s after an xrun"
            return "adaptation held: " + HELD_BY[cause].format(self.input_name(int(self.fs[HOLD_INPUT])))
        return REASONS[int(self.fs[REASON])]

    def dead_input_held(self):
        """True while adaptation is held by an inner mic in G that is flat or far below its level (not an xrun,
        not a clipping, not the reference): one for the main thread to drop."""
        cause, i = int(self.fs[HOLD_CAUSE]), int(self.fs[HOLD_INPUT])
        return (self.suspended is None and self.fs[HOLD] > 0 and cause in (kernels.HELD_FLAT, kernels.HELD_LOW)
                and i < self.counts[0] and self.watch.freeze[i] != 0)

    def input_name(self, i):
        """Role and device channel (1-based) of input `i` of the kernel's inputs: "inner 9", "outer 26",
        "reference"."""
        n_i, m_o, _ = self.counts
        role = "inner" if i < n_i else "outer" if i < n_i + m_o else "reference"
        return role if role == "reference" else f"{role} {int(self.in_cols[i]) + 1}"

    @property
    def block_s(self):
        return self.blocksize / self.fs_hz

    def recorded(self, start=None, stop=None):
        """Control-rate signals of samples ``start:stop`` (counted from the stream's start; default everything
        the ring still holds; a `stop` past the last sample recorded reads to it): outer mics (decimated),
        estimate e, reference x. From the ring, or from a window kept by :meth:`retain` that holds them; a
        ValueError where neither does."""
        n, rows = int(self.rec_pos[0]), self.rec.shape[0]
        start = max(n - rows, 0) if start is None else int(start)
        stop = n if stop is None else min(int(stop), n)  # (as a slice past the end: what is recorded)
        if not 0 <= start <= stop:
            raise ValueError(f"control samples {start}:{stop} are not recorded (0:{n} so far)")
        if start >= n - rows:
            data = np.take(self.rec, np.arange(start, stop), axis=0, mode="wrap")
        else:
            held = [(a, b, d) for (a, b), d in self._kept.items() if a <= start and stop <= b]
            if not held:
                raise ValueError(f"control samples {start}:{stop} have left the recording's ring "
                                 f"({rows} samples) and were not kept")
            a, _, d = held[0]
            data = d[start - a:stop - a]
        m_o = self.counts[1]
        return data[:, :m_o], data[:, m_o:2 * m_o], data[:, 2 * m_o]

    def retain(self, start, stop):
        """Keep the control samples ``start:stop`` (a window the evaluation reads) once they are recorded, before
        the ring overwrites them (main thread, as it polls); True once kept."""
        if (start, stop) in self._kept:
            return True
        if int(self.rec_pos[0]) < stop:
            return False
        outer, e, x = self.recorded(start, stop)
        self._kept[(start, stop)] = np.hstack([outer, e, x[:, None]])
        return True

    def log_rows(self, start, stop):
        """The per-block log and callback seconds of blocks ``start:stop`` from their rings (a ValueError for
        blocks the ring no longer holds)."""
        rows = self.log.shape[0]
        if not max(self.block - rows, 0) <= start <= stop <= self.block:
            raise ValueError(f"blocks {start}:{stop} are not in the log's ring ({self.block} blocks so far, "
                             f"{rows} rows)")
        idx = np.arange(start, stop) % rows
        return self.log[idx], self.callback_s[idx]
