"""Stateful sample-rate conversion by whole factors, block by block.

:class:`Decimator` and :class:`Interpolator` design a linear-phase Kaiser
low-pass, preallocate their state and output buffers for the largest block
they will see, and call the compiled kernels of :mod:`anc_audio.dsp.kernels`.
Both are exact LTI systems on the sample grid (for band-limited signals the
cascade is a pure delay of ``delay_samples`` high-rate samples), and any split
of a signal into blocks gives the same output.
"""

import numpy as np
from scipy import signal

from . import PASS_FRACTION, STOP_FRACTION, gemm, kernels


def lowpass(rate_hz, pass_hz, stop_hz, attenuation_db=60.0):
    """Linear-phase Kaiser low-pass FIR with unit DC gain, odd length.

    Parameters
    ----------
    rate_hz : float
        Sample rate of the filter.
    pass_hz, stop_hz : float
        Edges of the transition band.
    attenuation_db : float
        Stop-band attenuation (the pass-band ripple is the same fraction).
    """
    if not 0 < pass_hz < stop_hz <= rate_hz / 2:
        raise ValueError(f"low-pass edges {pass_hz:g} < {stop_hz:g} Hz must lie below {rate_hz / 2:g} Hz")
    n, beta = signal.kaiserord(attenuation_db, (stop_hz - pass_hz) / (rate_hz / 2))
    n += 1 - n % 2
    h = signal.firwin(n, (pass_hz + stop_hz) / 2, window=("kaiser", beta), fs=rate_hz)
    return h / h.sum()


def _phase_count(phase, frames, factor):
    """How many of `frames` high-rate samples starting at `phase` fall on the low-rate grid."""
    first = (factor - phase) % factor
    return 0 if first >= frames else (frames - 1 - first) // factor + 1


class Decimator:
    """Low-pass and keep every `factor`-th sample of selected columns of a block.

    Parameters
    ----------
    h : ndarray
        Anti-aliasing filter at the high rate.
    factor : int
    columns : sequence of int
        0-based columns of the input blocks to convert.
    max_frames : int
        Largest block that :meth:`process` will be given.
    """

    def __init__(self, h, factor, columns, max_frames):
        self.h = np.ascontiguousarray(h, float)
        self.factor = int(factor)
        self.columns = np.asarray(columns, np.int64)
        self.max_frames = int(max_frames)
        pad = np.zeros((gemm.WINDOWS_NC - 1) * self.factor)  # the tile's taps of the windows beside (zero)
        self._h_rev = np.concatenate([pad, self.h[::-1], pad]).astype(np.float32)
        # the history (and a row for the tile to read past its end), the outputs and their sums (a tile's panels)
        self._buf = np.zeros((len(self.h) + 2 * self.max_frames, len(self.columns)), np.float32)
        self._out = np.zeros((self.max_frames // self.factor + 1, len(self.columns)))
        self._work = np.zeros(len(self._out) * gemm.padded(len(self.columns), np.float32), np.float32)
        self._state = np.array([len(self.h) - 1, 0], np.int64)  # rows filled (silence before), phase

    @property
    def delay_samples(self):
        """Group delay in high-rate samples."""
        return (len(self.h) - 1) / 2

    def reset(self):
        """Forget the signal seen so far."""
        self._buf[:] = 0.0
        self._state[:] = (len(self.h) - 1, 0)

    def kernel_state(self):
        """The kernel's state (:class:`kernels.Decimation`), for a compiled caller that runs it itself."""
        return kernels.Decimation(self._h_rev, self.factor, self._buf, self._state, self._out, self._work)

    def process(self, x):
        """Convert a block (frames x channels, float32); returns a view of the new low-rate samples."""
        if x.shape[0] > self.max_frames:
            raise ValueError(f"block of {x.shape[0]} frames is longer than the {self.max_frames} prepared for")
        n = kernels.decimate(x, self.columns, *self.kernel_state())
        return self._out[:n]


class Interpolator:
    """Raise low-rate channels by `factor` (zero insertion and low-pass, gain `factor`).

    Parameters
    ----------
    g : ndarray
        Interpolation (anti-imaging) filter at the high rate, unit DC gain.
    factor : int
    channels : int
    max_frames : int
    """

    def __init__(self, g, factor, channels, max_frames):
        self.factor = int(factor)
        g = np.asarray(g, float)
        self.g = g
        taps = -(-len(g) // self.factor) * self.factor
        padded = np.zeros(taps)
        padded[: len(g)] = g
        # factor x J, each phase's taps oldest first
        self._poly = np.ascontiguousarray(self.factor * padded.reshape(-1, self.factor).T[:, ::-1])
        self.channels = int(channels)
        self.max_frames = int(max_frames)
        n_poly = self._poly.shape[1]
        m_max = self.max_frames // self.factor + 2
        self._hist = np.zeros((2 * n_poly + m_max, self.channels))
        self._state = np.array([n_poly, 0], np.int64)
        self._work = np.zeros(self.factor * self.channels)
        self._out = np.zeros((self.max_frames, self.channels))

    @property
    def delay_samples(self):
        """Group delay in high-rate samples."""
        return (len(self.g) - 1) / 2

    @property
    def history(self):
        """Low-rate samples the filter remembers."""
        return self._poly.shape[1]

    @property
    def phase(self):
        """High-rate sample index modulo the factor where the next block starts."""
        return int(self._state[1])

    def set_history(self, z, phase):
        """Continue as if the last low-rate samples had been `z` (history x channels, oldest first)."""
        n = self.history
        self._hist[:n] = np.asarray(z, float)
        self._state[:] = (n, phase)

    def needed(self, frames):
        """Low-rate samples that the next block of `frames` will consume."""
        return _phase_count(int(self._state[1]), frames, self.factor)

    def reset(self):
        """Forget the signal seen so far."""
        self._hist[:] = 0.0
        self._state[:] = (self.history, 0)

    def kernel_state(self):
        """The kernel's state (:class:`kernels.Interpolation`), for a compiled caller that runs it itself."""
        return kernels.Interpolation(self._poly, self.factor, self._hist, self._state, self._out, self._work)

    def process(self, z, frames):
        """Next `frames` high-rate samples (a view, frames x channels) from low-rate samples `z`."""
        if frames > self.max_frames:
            raise ValueError(f"block of {frames} frames is longer than the {self.max_frames} prepared for")
        need = self.needed(frames)
        if z.shape != (need, self.channels):
            raise ValueError(f"{frames} frames need {need} x {self.channels} low-rate samples, got {z.shape}")
        kernels.interpolate(np.ascontiguousarray(z, float), frames, *self.kernel_state())
        return self._out[:frames]


def control_lowpass(device_rate_hz, control_rate_hz, attenuation_db=60.0):
    """The controller's decimation and interpolation filter between the device and the control rate.

    Flat to PASS_FRACTION of the control rate, stopped from STOP_FRACTION of
    it. Calibration fits the paths through the same filter, so the FIRs model
    what the controller's kernels see.
    """
    return lowpass(device_rate_hz, PASS_FRACTION * control_rate_hz, STOP_FRACTION * control_rate_hz,
                   attenuation_db)
