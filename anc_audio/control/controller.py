"""The real-time controller: built from a calibration, run in the stream callback (DESIGN.md sections 8, 9).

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

from ..dsp.multirate import Decimator, Interpolator, control_lowpass
from ..errors import ControlError
from . import kernels
from .kernels import ADAPTING, DIVERGED, FROZEN, OFF, RAMPING, STOPPED

MODES = {OFF: "off", RAMPING: "ramping", ADAPTING: "adapting", FROZEN: "frozen", DIVERGED: "diverged",
         STOPPED: "stopped"}
REASONS = {kernels.NO_REASON: "", kernels.REASON_NAN: "NaN or Inf in the signals or the filters",
           kernels.REASON_NORM: "control filter norm beyond its bound",
           kernels.REASON_ERROR: "estimated error rose far above its level before control"}
FADE_S = 0.05  # fade-out on divergence or stop
ERROR_RISE = 4.0  # diverged when the smoothed |e|^2 exceeds this many times its level before control
XRUN_FREEZE_S = 0.1  # adaptation frozen this long after an xrun
SMOOTHING_S = 0.2  # time constant of the smoothed |e|^2
AUTO_MU = 0.1  # step: auto, a fraction of the stability limit of the delayed update
LOG_FIELDS = ("mode", "reason", "e_power", "w_norm2", "peak", "control_samples", "xrun")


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


def fir_response(taps, f, rate_hz):
    """Response (R x S) at f of a lag-first FIR (L, R, S)."""
    z = np.exp(-2j * np.pi * f * np.arange(taps.shape[0]) / rate_hz)
    return np.tensordot(z, taps, axes=(0, 0))


class Controller:
    """FELMS with the scattered-error estimator, safety beside it.

    Parameters
    ----------
    rig : Rig
    calibration : Calibration
        From :func:`anc_audio.calibration.store.load` (so it matches the rig).
    blocksize : int
        Frames per callback.
    record_s : float
        Control-rate signals kept for the evaluation (seconds).
    step : float or 'auto', optional
        Default: the rig's ``control.step``.
    """

    def __init__(self, rig, calibration, blocksize, record_s=120.0, step=None):
        ch, ctl = rig.channels, rig.control
        if ctl.reference != "tonal":
            raise ControlError(f"{rig.path}: control.reference: {ctl.reference!r}: the controller runs tonal "
                               "references so far (calibration already fits broadband paths)")
        self.rig = rig
        self.fs_hz = rig.device.samplerate_hz
        self.rate_hz = ctl.rate_hz
        self.factor = int(round(self.fs_hz / self.rate_hz))
        self.blocksize = int(blocksize)
        n_i, m_o, A = len(ch.inner), len(ch.outer), len(ch.actuators)
        self.counts = (n_i, m_o, A)
        self.G = dense(calibration.firs["G"])
        self.H_i = dense(calibration.firs["H_i"])
        H_p = dense(calibration.firs["H_p"])
        self.H = compose(self.G, H_p, self.H_i)
        K, R = ctl.taps, 1
        self.W = np.zeros((K, A, R))
        # the reference: generated with the primary's drive, else read from the reference input
        self.generated = ch.primary is not None
        if not self.generated and ch.reference is None:
            raise ControlError(f"{rig.path}: channels: no primary output and no reference input: the controller "
                               "needs the primary's electric drive as its reference")
        cols = list(ch.inner) + list(ch.outer) + ([] if self.generated else [ch.reference])
        self.in_cols = np.array(cols, np.int64) - 1
        self.act_cols = np.array(ch.actuators, np.int64) - 1
        self.primary_col = -1 if ch.primary is None else ch.primary - 1
        self.ref_col = -1 if self.generated else n_i + m_o
        self.primary_level = ctl.primary_level
        # multirate front-end, with the calibration's own chain: the dsp classes hold the state, the block
        # kernel calls their kernels on it
        h = control_lowpass(self.fs_hz, self.rate_hz)
        self.decimator = Decimator(h, self.factor, self.in_cols, self.blocksize)
        self.interpolator = Interpolator(h, self.factor, A, self.blocksize)
        k_max = self.blocksize // self.factor + 2
        # FELMS state
        Jh = self.H.shape[0]
        self.p_hist = np.zeros((self.G.shape[0], n_i))
        self.u_hist = np.zeros((self.H_i.shape[0], A))
        self.x_hist = np.zeros((K + Jh - 1, R))
        self.e_hist = np.zeros((Jh, m_o))
        self.pos = np.full(4, -1, np.int64)
        self.f = np.zeros(A)
        self.u_blk, self.e_blk, self.x_blk = np.zeros((k_max, A)), np.zeros((k_max, m_o)), np.zeros((k_max, R))
        # steering and safety
        f0 = ctl.frequency_hz
        self.H_f0 = fir_response(self.H, f0, self.rate_hz)
        self.auto = (step or ctl.step) == "auto"
        self.alpha = self.auto_step() if self.auto else float(step or ctl.step)
        self.gamma = 1.0 - self.alpha * ctl.leakage
        w_max = 10 * rig.safety.output_limit * np.sqrt(A * K) / (self.primary_level if self.generated else 0.1)
        self.settings = np.array([n_i, m_o, f0, self.rate_hz, max(rig.safety.ramp_s, 1e-3), FADE_S, w_max,
                                  ERROR_RISE, rig.safety.output_limit, 1.0 / (SMOOTHING_S * self.rate_hz),
                                  XRUN_FREEZE_S * self.rate_hz, self.primary_level], float)
        self.fs = np.zeros(10)
        self.fs[1], self.fs[2] = self.alpha, self.gamma
        n_blocks = int(record_s * self.fs_hz / self.blocksize) + 2
        self.log = np.zeros((n_blocks, len(LOG_FIELDS)))
        self.callback_s = np.zeros(n_blocks)
        self.rec = np.zeros((int(record_s * self.rate_hz) + k_max, 2 * m_o + 1))
        self.rec_pos = np.zeros(1, np.int64)
        self.block = 0
        self.xruns = 0
        self._warm_up()

    # ------------------------------------------------------------ the step
    def auto_step(self, x_power=None):
        """A stable, fast step from the calibrated H at f0, normalised by the reference power.

        The update is a gradient step on |e|^2 delayed by the FIR length J of H:
        its fastest mode, of gain alpha P_x K s_max^2 / 2 per sample, is kept at
        a fraction AUTO_MU of pi / (2 J + 1), where a loop delayed by J samples
        stops being stable. P_x is the mean square of the reference: 0.5 for the
        generated tone; measured before control for a reference input (until then,
        that of a tone at `control.primary_level`).
        """
        s_max = np.linalg.svd(self.H_f0, compute_uv=False)[0]
        J = self.H.shape[0]
        K = self.W.shape[0]
        if x_power is None:
            x_power = 0.5 if self.generated else 0.5 * self.primary_level**2
        return float(AUTO_MU * (np.pi / (2 * J + 1)) / (0.5 * x_power * K * s_max**2))

    # ---------------------------------------------------------- callback
    def _call(self, indata, outdata, xrun):
        row = min(self.block, self.log.shape[0] - 1)
        kernels.process_block(indata, outdata, self.in_cols, self.act_cols, self.primary_col, self.ref_col, xrun,
                              *self.decimator.kernel_state(), *self.interpolator.kernel_state(), self.G, self.H_i, self.H, self.W, self.p_hist, self.u_hist,
                              self.x_hist, self.e_hist, self.pos, self.f, self.u_blk, self.e_blk, self.x_blk,
                              self.fs, self.settings, self.log, row, self.rec, self.rec_pos)

    def callback(self, indata, outdata, frames, time_info, status):
        """The stream callback: one call into the compiled block kernel."""
        t0 = time.perf_counter()
        xrun = 1 if (status.input_overflow or status.output_underflow) else 0
        self.xruns += xrun
        self._call(indata, outdata, xrun)
        if self.block < self.callback_s.shape[0]:
            self.callback_s[self.block] = time.perf_counter() - t0
        self.block += 1

    def _warm_up(self):
        """Compile and run the kernel once on silence, then forget it (before any stream opens)."""
        saved = [a.copy() for a in self._state_arrays()]
        indata = np.zeros((self.blocksize, self.rig.device.inputs), np.float32)
        outdata = np.zeros((self.blocksize, self.rig.device.outputs), np.float32)
        self._call(indata, outdata, 0)
        for a, b in zip(self._state_arrays(), saved):
            a[...] = b
        self.rec_pos[0] = 0

    def _state_arrays(self):
        return (*self.decimator.kernel_state()[2:], *self.interpolator.kernel_state()[1:], self.W,
                self.p_hist, self.u_hist, self.x_hist, self.e_hist, self.pos, self.fs, self.log, self.rec)

    # ---------------------------------------------------------- steering
    def start_control(self):
        """Take the error level so far as the baseline (and, with ``step: auto`` and a reference input, the
        reference's power for the step), then ramp in and adapt."""
        self.fs[4] = max(self.fs[5], 1e-30)
        if self.auto and not self.generated:
            x = self.recorded()[2]
            power = float(np.mean(x[len(x) // 5:] ** 2)) if len(x) > 10 else 0.0
            if power > 0:
                self.set_step(self.auto_step(power))
        self.fs[0] = RAMPING

    def stop(self):
        """Fade the loudspeakers out (within 50 ms) and stop adapting."""
        if self.fs[0] != DIVERGED:
            self.fs[0] = STOPPED

    def set_step(self, alpha):
        """Change the step (and keep the leakage)."""
        self.fs[1] = alpha
        self.fs[2] = 1.0 - alpha * self.rig.control.leakage

    @property
    def mode(self):
        return MODES[int(self.fs[0])]

    @property
    def faded(self):
        """True when the output gain is back to zero."""
        return self.fs[3] <= 0.0

    @property
    def diverged(self):
        return int(self.fs[0]) == DIVERGED

    @property
    def reason(self):
        return REASONS[int(self.fs[7])]

    @property
    def block_s(self):
        return self.blocksize / self.fs_hz

    def recorded(self):
        """Control-rate signals so far: outer mics (decimated), estimate e, reference x."""
        n = int(self.rec_pos[0])
        m_o = self.counts[1]
        return self.rec[:n, :m_o], self.rec[:n, m_o:2 * m_o], self.rec[:n, 2 * m_o]
