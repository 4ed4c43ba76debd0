"""The physics of a simulated rig, sample by sample: what its microphones record for a drive.

:class:`Simulator` turns blocks of loudspeaker drive (the device's output
channels, float32 full scale) into blocks of microphone signals (the device's
input channels), through the scene's transfer matrices as causal FIRs. It
knows nothing of streams or callbacks: :mod:`anc_audio.backends.loopback` runs
it as a sound card, :mod:`anc_audio.backends.jack_sim` as a JACK client.

Signal chain of every acoustic path (docs/design.md section 9)::

    drive --loudspeaker distortion--> decimate--> internal rate --loudspeaker gain, band-pass--> acoustics (FIR)
          --+ background noise--> interpolate --+ mic self-noise--> mic gain --clip--> recorded

The acoustics are band-limited to 1.25 times the top of the rig's band, so
they run at a low internal rate (3 kHz for 48 kHz and a 600 Hz band) and the
resampling is stateful and linear phase; the converter latency is the
resampling filters' delay plus the rest as a fractional delay in the FIRs, so
every path is delayed by exactly ``latency_samples``. The reference input, when
the rig has one, carries the primary's electric drive delayed by the same
latency (a loopback cable through the same converters), or, where the scene
has a ``reference_mic``, what that mic hears (the primary and the
loudspeakers: one more receiver of the scene, with a mic's noise, gain and faults).

Units: drives and recordings in full scale; the true fields (:meth:`read_truth`)
in pascals at the microphones, before the mic gain.
"""

import collections
import threading
from dataclasses import replace

import numpy as np
from scipy.signal import butter, sosfilt

from ..acoustics import scene as scenes
from ..dsp.multirate import Decimator, Interpolator, lowpass
from ..errors import DeviceError, SceneError
from . import sim_kernels
from .lab_drift import LabDrift, end_of_calibration, knocked_scenes
from .sim_paths import (  # noqa: F401
    PRIMARY_DRIVE, Paths, PathDesign, internal_factor, loudspeaker_distortion, loudspeaker_response)

# Stop-band attenuation of the resampling filters (their pass-band ripple is the same fraction).
RESAMPLING_ATTENUATION_DB = 60.0
P_REF = 20e-6  # Pa, 0 dB SPL
FAULTS = ("dead_mic", "stuck_mic", "clipping", "xrun")
STUCK_AT = 0.25  # a stuck converter's reading (full scale 1)


def converters(rig, frequencies=None):
    """The simulated converters of `rig`: (internal decimation factor, resampling filter, latency in samples).

    Checked from the rig alone (``anc-audio check`` calls it): the latency must cover the resampling
    filters' delay, and an internal rate must exist for the scene's frequency grid.

    Raises
    ------
    SceneError
        ``FILE: scene.KEY: ...`` on one line.
    """
    sc = rig.scene
    if frequencies is None:
        frequencies = scenes.frequency_grid(sc.band_hz, sc.frequency_step_hz)
    rate = rig.device.samplerate_hz
    try:
        factor = internal_factor(rate, frequencies[-1], frequencies[0])
    except SceneError as exc:
        raise SceneError(f"{rig.path}: scene.frequency_step_hz: {exc}") from None
    h = lowpass(rate, frequencies[-1], rate / factor - frequencies[-1], RESAMPLING_ATTENUATION_DB)
    latency = int(round(sc.latency_s * rate))
    chain = len(h) - 1  # two linear-phase filters of len(h) taps
    if latency < chain:
        raise SceneError(f"{rig.path}: scene.latency_s: {sc.latency_s * 1e3:g} ms is below the simulator's "
                         f"resampling delay of {chain / rate * 1e3:.2f} ms")
    return factor, h, latency


class Simulator:
    """A simulated rig: scene physics, loudspeakers, microphones, noise, latency and faults.

    Parameters
    ----------
    rig : Rig
        A rig with a scene.
    transfer : Transfer, optional
        The scene's transfer matrices (default: from the cache, computed if needed).
    noise : bool
        Background and microphone self-noise on (the rig's levels) or off.
    max_frames : int, optional
        Largest block :meth:`process` will be given (default: 8 x the rig's block size).
    cache_dir : path, optional
        Where scenes are cached (default: ``cache/`` beside the rig file).
    """

    def __init__(self, rig, transfer=None, noise=True, max_frames=None, cache_dir=None):
        if rig.scene is None:
            raise SceneError(f"{rig.path}: scene: a simulated rig needs a scene")
        self.rig = rig
        sc = rig.scene
        ch = rig.channels
        self.rate_hz = rig.device.samplerate_hz
        self.inputs, self.outputs = rig.device.inputs, rig.device.outputs
        self.max_frames = int(max_frames or 8 * rig.device.blocksize)
        self._cache_dir = cache_dir or scenes.default_cache_dir(rig)
        self._spec = scenes.spec_from_rig(rig)
        freqs = scenes.frequency_grid(sc.band_hz, sc.frequency_step_hz)
        sd = sc.between_stages
        self.drift = None if sd is None else LabDrift(sd, sc.temperature_c, sc.seed, len(self._spec.receivers))
        self._transfer = transfer or scenes.load_or_compute(self._spec, freqs, self._cache_dir, rig.name,
                                                            along=knocked_scenes(sc, self._spec))
        self.frequencies = self._transfer.frequencies
        # resampling, and the converter latency around it
        self.factor, h, self.latency_samples = converters(rig, self.frequencies)
        self.internal_rate_hz = self.rate_hz / self.factor
        self._rest_s = (self.latency_samples - (len(h) - 1)) / self.rate_hz

        # channels, 0-based: sources are the actuators then the primary; mics the inner then the outer
        self._mic_cols = np.array(ch.inner + ch.outer, np.int64) - 1
        self._act_cols = np.array(ch.actuators, np.int64) - 1
        self._primary_col = None if ch.primary is None else ch.primary - 1
        self._reference_col = None if ch.reference is None else ch.reference - 1
        self.mics, self.actuators = len(self._mic_cols), len(self._act_cols)
        # the scene's receivers: the mics, then the reference mic of an acoustic reference (the fault arrays'
        # last slot, the reference's, is then that mic's)
        self._reference_mic = sc.reference_mic is not None
        self.receivers = self.mics + self._reference_mic
        self._rec_cols = np.r_[self._mic_cols, [self._reference_col] if self._reference_mic else []].astype(np.int64)
        rng = np.random.default_rng(sc.seed)
        spread = sc.gain_spread_db
        self.loudspeaker_gain = 10 ** (rng.uniform(-spread, spread, self.actuators + 1) / 20)
        self.mic_gain = 10 ** (rng.uniform(-spread, spread, self.mics) / 20)
        self._receiver_gain = np.r_[self.mic_gain, 10 ** (rng.uniform(-spread, spread, self.receivers - self.mics)
                                                          / 20)]
        seeds = np.random.SeedSequence(sc.seed).spawn(2)
        self._rng_noise, self._rng_primary = (np.random.default_rng(x) for x in seeds)

        S = self.actuators + 1
        # the drive is decimated straight from the device's output block, or from a work block that
        # holds the actuators and the internally generated primary
        cols = np.r_[self._act_cols, self._primary_col] if self._primary_col is not None else np.arange(S)
        self._decimator = Decimator(h, self.factor, cols, self.max_frames)
        self._interpolator = Interpolator(h, self.factor, self.receivers, self.max_frames)
        # the true fields go through their own interpolator, primed from the last low-rate samples
        self._truth_interpolator = Interpolator(h, self.factor, 3 * self.mics, self.max_frames)
        self._truth_start = False
        k_max = self.max_frames // self.factor + 1
        g2 = np.sum(h**2) * self.factor  # variance gain of the interpolator for white low-rate noise
        self.noise = bool(noise)
        # Background noise: white in the simulated band, its RMS the rig's level. Mic self-noise: white
        # with the density of its level spread over the device's whole band, kept in the simulated band.
        background = (P_REF * 10 ** (sc.noise.background_db_spl / 20)) ** 2
        self_noise = (P_REF * 10 ** (sc.noise.mic_self_db_spl / 20)) ** 2 * self.internal_rate_hz / self.rate_hz
        self._noise_sigma = np.sqrt((background + self_noise) / g2)

        # state touched by the stream thread only
        self._drive = np.zeros((self.max_frames, S), np.float32)
        self._out = np.zeros((self.max_frames, self.inputs), np.float32)
        self._reference = np.zeros(self.latency_samples, np.float32)
        self._k_max = k_max
        # low-rate drive history, time-major: the actuators, and the primary
        self._hist_act = np.zeros((0, self.actuators), np.float32)
        self._hist_primary = np.zeros((0, 1), np.float32)
        self._filled = 0
        self._work = {}
        self.samples = 0  # device samples processed so far

        # state set by the user's thread and read once per block
        self._lock = threading.Lock()
        self.temperature_c = sc.temperature_c
        self.body_offset_m = np.zeros(3)
        self.body_present = True
        # faults, per mic and (last) the reference input: no signal, a preamp's gain, a stuck converter's value
        self._dead = np.zeros(self.mics + 1, bool)
        self._overdrive = np.ones(self.mics + 1)
        self._stuck = np.zeros(self.mics + 1)
        self._hiss = np.zeros(self.mics + 1)  # RMS of a dead input's own noise (full scale 1)
        self._rng_hiss = np.random.default_rng(7)
        self._drift_gain = np.ones(self.receivers)
        self._scale = self._receiver_scale.copy()  # full scale per Pa of each receiver, faults included
        self._xruns_pending = 0
        self._calibrator = None  # (mic, amplitude in Pa, radians per sample, first sample) while one is held
        self._truth_on = False
        self._truth = collections.deque()
        self._primary_signal = ("tone", np.asarray(rig.control.frequencies, float), PRIMARY_DRIVE)
        tones = self._primary_signal[1]
        self._tone = (np.zeros(len(tones)), 0, tones, tones, 0)  # phase, from sample, from Hz, to Hz, glide samples
        # the primary's noise, band-limited to where the paths are modelled (4th-order Butterworth), unit RMS
        self._noise_sos = butter(4, self.frequencies[-1], fs=self.rate_hz, output="sos")
        self._noise_zi = np.zeros((self._noise_sos.shape[0], 2))
        self._noise_gain = 1.0 / np.sqrt(2 * self.frequencies[-1] / self.rate_hz)
        self._paths_design = PathDesign(self._spec, self._transfer, sc, self.internal_rate_hz, self._rest_s,
                                        self.loudspeaker_gain)
        self._present, self._removed = self._paths_design.design(self._transfer.present, self._transfer.removed)
        self._paths = self._present
        self._knocked_design = None  # the paths' design at the knocked receivers (scene.between_stages)

    # ------------------------------------------------------------ user methods
    def remove_body(self):
        """Take the body out of the field (the mics then record the free field); with a lab's drift, the move
        takes its minutes on the lab clock (:meth:`drift_to_now`)."""
        self._moved(False)
        with self._lock:
            self.body_present = False
            self._paths = self._removed

    def insert_body(self, offset_m=None):
        """Put the body back, optionally `offset_m` (x, y, z in metres) off its first position.

        An offset needs the scene of the moved body: seconds for a sphere, a full
        scene computation (cached) for a BEM body.
        """
        self._moved(True)
        offset = np.zeros(3) if offset_m is None else np.asarray(offset_m, float)
        with self._lock:
            if not np.allclose(offset, self.body_offset_m):
                self._redesign(offset, self.temperature_c)
            self.body_present = True
            self._paths = self._present

    def _moved(self, present):
        """A move of the body on a drifting lab's clock (none when it is already where it is asked to be)."""
        if self.drift is not None and self.drift.held_minutes is None and present != self.body_present:
            self.drift.moves += 1
            self.drift_to_now()

    def drift_to_now(self, compute=True):
        """Bring the lab's drift (``scene.between_stages``) to the clock's time now: the air's temperature, the
        mics' gains, the knocked mics once the body has moved. Between takes (a redesign of the paths: up to
        a second; the first knock computes the knocked mics' scene, cached, unless not `compute`). No drift:
        nothing."""
        d = self.drift
        if d is None:
            return
        minutes = d.minutes(self.samples / self.rate_hz)
        self._drift_gain = d.gains(minutes)
        self._rescale()
        temperature = round(d.temperature_c(minutes), 4)
        ready = compute or self._knocked_design is not None
        knock = d.knocked and ready and self._paths_design is not self.knocked_design()
        if knock or temperature != self.temperature_c:
            with self._lock:
                if knock:
                    self._paths_design = self.knocked_design()
                self._redesign(self.body_offset_m, temperature)
                self._paths = self._present if self.body_present else self._removed

    def after_calibration(self, calibration):
        """The lab as `calibration` left it, for a run: the clock held at the end of its last take
        (:func:`~anc_audio.backends.lab_drift.end_of_calibration`). No drift: nothing."""
        if self.drift is not None:
            self.drift.hold(*end_of_calibration(calibration, self.drift.spec))
            self.drift_to_now()

    def hold_lab(self):
        """Stop a drifting lab's clock where it is (the calibration's last take has ended: the body's return
        for the run is not counted). No drift: nothing."""
        if self.drift is not None and self.drift.held_minutes is None:
            self.drift.hold(self.drift.minutes(self.samples / self.rate_hz), self.drift.moves)
            self.drift_to_now(compute=False)  # (after a failed take too: no scene computed on the way out)

    def knocked_design(self):
        """The paths' design with every receiver at its knocked position (its scene from the cache, where the
        scene's own computation put it, else computed and cached: a full BEM run for a BEM body)."""
        if self._knocked_design is None:
            spec = self.drift.knocked_spec(self._spec)
            tr = scenes.load_or_compute(spec, self.frequencies, self._cache_dir, self.rig.name)
            self._knocked_design = PathDesign(spec, tr, self.rig.scene, self.internal_rate_hz, self._rest_s,
                                              self.loudspeaker_gain)
        return self._knocked_design

    def set_temperature(self, temperature_c):
        """Change the air temperature: every path's speed of sound drifts, c = 331.3 + 0.606 T."""
        with self._lock:
            self._redesign(self.body_offset_m, float(temperature_c))
            self._paths = self._present if self.body_present else self._removed

    def _redesign(self, offset, temperature_c):
        from ..rig import speed_of_sound

        design = self._paths_design  # the receivers' own, or their knocked positions'
        ratio = self._spec.speed_of_sound / speed_of_sound(temperature_c)
        if np.any(offset != 0):
            tr = self.moved_transfer(offset)
            present, removed = tr.present, tr.removed
            if ratio != 1.0:
                raise SceneError("a moved body and a temperature change cannot be simulated together yet")
        elif ratio != 1.0:
            present, removed = design.warped(ratio)
        else:
            present, removed = design.transfer.present, design.transfer.removed
        self._present, self._removed = design.design(present, removed, ratio)
        self.body_offset_m = offset
        self.temperature_c = temperature_c

    def moved_transfer(self, offset):
        """The scene's transfer matrices with the body moved by `offset` (m): from the cache, else computed
        and cached (a full BEM run for a box: call it before a stream starts)."""
        spec = self._paths_design.spec
        moved = replace(spec.body, center=tuple(np.asarray(spec.body.center) + np.asarray(offset, float)))
        return scenes.load_or_compute(replace(spec, body=moved), self.frequencies, self._cache_dir,
                                      self.rig.name)

    def set_primary(self, kind="tone", frequency_hz=None, level=PRIMARY_DRIVE, over_s=0.0):
        """What drives the primary source when the rig gives it no output channel.

        Parameters
        ----------
        kind : {'tone', 'noise', 'off'}
            'noise': Gaussian noise band-limited to the simulated band (the top of the scene's frequencies).
        frequency_hz : float or sequence of float, optional
            Of the tone, or the tones (default: the rig's control tones); several play as the level times the
            mean of their sines, as the controller plays them.
        level : float
            Peak (tone) or RMS (noise) of the electric drive, full scale.
        over_s : float
            A tone playing now glides to the new frequencies over this long (linearly in frequency, the phase
            continuous, as a machine's speed changes); 0: at once (still phase-continuous).
        """
        if kind not in ("tone", "noise", "off"):
            raise ValueError(f"primary signal {kind!r}: expected 'tone', 'noise' or 'off'")
        tones = np.atleast_1d(np.asarray(self.rig.control.frequencies if frequency_hz is None else frequency_hz,
                                         float))
        with self._lock:
            was = self._primary_signal
            if was[0] == "tone" and kind == "tone" and was[1].shape == tones.shape:
                # from the phase and frequency the tone has now, gliding over the next over_s
                n = self.samples
                self._tone = (self._tone_phase(n), n, self._tone_frequency(n), tones,
                              max(int(round(over_s * self.rate_hz)), 0))
            else:
                self._tone = (np.zeros(len(tones)), 0, tones, tones, 0)
            self._primary_signal = (kind, tones, float(level))

    @property
    def primary_level(self):
        """The level of the primary's drive now (peak of a tone, RMS of noise), full scale."""
        return self._primary_signal[2]

    def _tone_frequency(self, n):
        """The primary tones' frequencies at sample n (gliding or not)."""
        _, n0, f0, f1, length = self._tone
        frac = 1.0 if length == 0 else min(max((n - n0) / length, 0.0), 1.0)
        return f0 + (f1 - f0) * frac

    def _tone_phase(self, n):
        """The primary tones' phases (rad, tones x samples) at the samples `n` (an array, or one sample: then
        one per tone): exact, a quadratic during a glide and linear after it (a steady tone from sample 0:
        2 pi f n / rate, as it always was)."""
        phase0, n0, f0, f1, length = self._tone
        m = np.atleast_1d(np.asarray(n) - n0)
        if length == 0:
            phase = phase0[:, None] + 2 * np.pi * f1[:, None] * m / self.rate_hz
        else:
            g = np.minimum(m, length)
            phase = phase0[:, None] + 2 * np.pi * (f0[:, None] * g + 0.5 * (f1 - f0)[:, None] * g * g / length
                                                   + f1[:, None] * np.maximum(m - length, 0)) / self.rate_hz
        return phase if np.ndim(n) else phase[:, 0]

    @property
    def scene_transfer(self):
        """The scene's transfer matrices (present, removed) at its own frequencies, as computed (no chain)."""
        return self._transfer

    @property
    def actuator_columns(self):
        """0-based output columns of the actuators."""
        return self._act_cols

    @property
    def primary_internal(self):
        """True when the simulator drives the primary itself (the rig has no primary output channel)."""
        return self._primary_col is None

    def inject_fault(self, kind, channel=None, gain_db=30.0, noise_dbfs=None):
        """Break something, as it happens on hardware.

        Parameters
        ----------
        kind : {'dead_mic', 'stuck_mic', 'clipping', 'xrun'}
            'dead_mic': the input `channel` reads a flat zero, or its preamp's
            hiss only, at `noise_dbfs` (RMS) when given. 'stuck_mic': it
            reads STUCK_AT for ever. 'clipping': the preamp of `channel` (every
            mic when None) gains `gain_db`, so that the input clips at full
            scale. 'xrun': the next block is dropped (the stream reports it in
            the callback's status).
        channel : int, optional
            1-based device input channel of a mic or of the reference.
        """
        if kind not in FAULTS:
            raise ValueError(f"fault {kind!r}: expected one of {', '.join(FAULTS)}")
        if kind == "xrun":
            self._xruns_pending += 1
            return
        mics = slice(0, self.mics) if channel is None and kind == "clipping" else self._mic_index(channel)
        if kind == "dead_mic":
            self._dead[mics] = True
            self._hiss[mics] = 0.0 if noise_dbfs is None else 10 ** (noise_dbfs / 20)
        elif kind == "stuck_mic":
            self._dead[mics] = True
            self._stuck[mics] = STUCK_AT
        else:
            self._overdrive[mics] = 10 ** (gain_db / 20)
        self._rescale()

    def _rescale(self):
        """Each receiver's full scale per pascal: its gain (drifting, with a lab's drift), its faults."""
        R = self.receivers
        self._scale = self._receiver_scale * self._overdrive[:R] * ~self._dead[:R]

    def hold_calibrator(self, channel, spl_db=94.0, frequency_hz=1000.0):
        """A sound calibrator held on the mic of input `channel` (1-based): a tone of `spl_db` dB SPL (RMS) at
        `frequency_hz` at its capsule, on top of what it hears, until :meth:`release_calibrator`."""
        m = self._mic_index(channel)
        if m == self.mics:
            raise DeviceError(f"input channel {channel} is the reference, not a mic")
        amplitude = np.sqrt(2) * P_REF * 10 ** (spl_db / 20)
        self._calibrator = (m, amplitude, 2 * np.pi * frequency_hz / self.rate_hz, self.samples)

    def release_calibrator(self):
        self._calibrator = None

    def clear_faults(self):
        """Every mic works again."""
        self._dead[:] = False
        self._overdrive[:] = 1.0
        self._stuck[:] = 0.0
        self._hiss[:] = 0.0
        self._rescale()
        self._xruns_pending = 0

    def take_xrun(self):
        """True (once per injected xrun) when the next block is to be dropped; for the stream."""
        if self._xruns_pending:
            self._xruns_pending -= 1
            return True
        return False

    def _mic_index(self, channel):
        """The fault arrays' index of input `channel` (1-based): a mic's, or the last for the reference."""
        if self._reference_col is not None and channel == self._reference_col + 1:
            return self.mics
        hits = np.flatnonzero(self._mic_cols == (channel or 0) - 1)
        if not hits.size:
            raise DeviceError(f"input channel {channel} is not a mic or the reference of rig {self.rig.name}")
        return int(hits[0])

    def record_truth(self, on=True):
        """Keep the true fields of every block from now on (see :meth:`read_truth`)."""
        self._truth.clear()
        self._truth_start = bool(on)
        self._truth_on = bool(on)

    def read_truth(self):
        """True fields at the mics since the last call, in Pa, aligned with the recorded samples.

        Returns
        -------
        dict of ndarray (frames x mics)
            'incident': the primary's field with no body; 'scattered': the
            primary's field scattered by the body; 'actuators': the total field
            of the loudspeakers. Noise is not in them. 'start': the index of
            the first sample, counted in samples simulated since the simulator
            was built.
        """
        chunks = self.truth_chunks()
        keys = ("incident", "scattered", "actuators")
        both = np.concatenate([c for _, c in chunks]) if chunks else np.zeros((0, 3 * self.mics))
        out = {k: both[:, i * self.mics:(i + 1) * self.mics] for i, k in enumerate(keys)}
        out["start"] = chunks[0][0] if chunks else self.samples
        return out

    def truth_chunks(self):
        """The blocks of true fields since the last call, unjoined: [(start, frames x (incident, scattered,
        actuators) x mics)], for a reader that keeps only some of them (joining costs a copy)."""
        chunks = []
        while self._truth:  # a deque: the stream thread appends while this thread pops
            chunks.append(self._truth.popleft())
        return chunks

    @property
    def mic_scale(self):
        """Full scale per pascal of each mic (inner then outer), its gain included."""
        return self._receiver_scale[:self.mics]

    @property
    def _receiver_scale(self):
        """Full scale per pascal of each receiver: the mics, then a reference mic."""
        return self._receiver_gain * self._drift_gain / self.rig.scene.mic_full_scale_pa

    def transfer(self, frequencies, present=None):
        """The simulator's own transfer matrices: what an ideal measurement of it would give.

        Recorded full scale per full scale of drive, mics (inner, outer) x
        sources (actuators, primary), at `frequencies` (Hz): the FIRs in use,
        the loudspeakers, gains, latency and resampling filters included,
        noise, faults and clipping not.

        Parameters
        ----------
        frequencies : array_like (F,)
        present : bool, optional
            Body present or removed (default: as it is now).
        """
        from ..dsp.fir import response

        f = np.asarray(frequencies, float)
        present = self.body_present if present is None else present
        A = self.actuators
        paths = self._present if present else self._removed
        act = paths.actuator_fir.response(f)[:, :self.mics]
        prim = paths.primary_fir.response(f)[:, :self.mics]
        out = np.concatenate([act[:, :, :A] + present * act[:, :, A:], prim[:, :, :1] + present * prim[:, :, 1:]],
                             axis=2)
        chain = response(self._decimator.h, f, self.rate_hz) * response(self._interpolator.g, f, self.rate_hz)
        return out * chain[:, None, None] * self.mic_scale[None, :, None]

    def source_model(self, frequencies):
        """The direct field (body removed) of every source at every mic, as a model of the sources predicts it:
        what an in-situ calibration subtracts (:mod:`~anc_audio.calibration.separation`). Units and layout as
        :meth:`transfer`; the primary's column per unit of the reference input where the primary has no output
        (as the calibration measures it).

        The model is the simulator's own removed field times the model's errors
        (:mod:`~anc_audio.acoustics.source_model`, drawn from the scene's seed). Equivalently, the mics are where
        the rig says and the model believes them elsewhere: the scene (its cache) is the rig's."""
        from ..acoustics import source_model
        from ..rig import speed_of_sound

        f = np.asarray(frequencies, float)
        D = self.transfer(f, present=False)
        errors = source_model.draw(self.rig.scene, self.actuators + 1, self.mics)
        c = speed_of_sound(self.temperature_c)
        for i, fi in enumerate(f):
            D[i] *= source_model.factors(self._spec, errors, 2 * np.pi * fi / c, self.mics)
        if self._primary_col is None:  # measured against the reference: the drive, latency_samples late
            D[:, :, -1] *= np.exp(2j * np.pi * f * self.latency_samples / self.rate_hz)[:, None]
        return D

    @property
    def paths(self):
        """The acoustic paths in use (body present or removed)."""
        return self._paths

    # ----------------------------------------------------------- the signal
    def _primary_drive(self, frames):
        kind, tones, level = self._primary_signal
        n = self.samples + np.arange(frames)
        if kind == "tone":
            return level * np.mean(np.sin(self._tone_phase(n)), axis=0)
        if kind == "noise":
            white = self._rng_primary.standard_normal(frames)
            out, self._noise_zi = sosfilt(self._noise_sos, white, zi=self._noise_zi)
            return level * self._noise_gain * out
        return np.zeros(frames)

    def process(self, dac):
        """Recorded input block (frames x inputs, float32) for a block of drive (frames x outputs).

        Sample n of the result is what the mics record while sample n of `dac`
        is played: every path is delayed by its propagation time plus
        ``latency_samples``. The returned array is reused by the next call.
        """
        frames = dac.shape[0]
        if dac.shape[1] != self.outputs:
            raise DeviceError(f"drive has {dac.shape[1]} channels, the simulated device {self.outputs} outputs")
        if frames > self.max_frames:
            raise DeviceError(f"block of {frames} frames is longer than the {self.max_frames} the simulator "
                              "was built for (max_frames)")
        paths = self._paths
        if self._primary_col is None:
            drive = self._drive[:frames]
            drive[:, :-1] = dac[:, self._act_cols]
            drive[:, -1] = self._primary_drive(frames)
            primary = drive[:, -1]
        else:
            drive, primary = dac, dac[:, self._primary_col]
        if self.rig.scene.loudspeaker_thd > 0:  # the loudspeakers', not the reference's (electric) drive
            drive = loudspeaker_distortion(drive, self.rig.scene.loudspeaker_thd)
        z = self._decimator.process(drive)
        k = z.shape[0]
        if self._truth_start:
            n = self._truth_interpolator.history
            recent = np.zeros((n, 3 * self.mics))
            if self._filled >= paths.history + n:
                recent[:] = np.concatenate([f[:, :self.mics] for f in self._fields(paths, self._filled, n)], axis=1)
            self._truth_interpolator.set_history(recent, self._interpolator.phase)
            self._truth_start = False
        self._append(z, paths)
        incident, scattered, act = self._fields(paths, self._filled, k)
        acoustic = (act + incident + scattered).astype(float)
        if self.noise:
            acoustic += self._noise_sigma * self._rng_noise.standard_normal((k, self.receivers))
        pressure = self._interpolator.process(acoustic, frames)
        held = self._calibrator
        if held is not None:
            m, amplitude, w, start = held
            pressure[:, m] += amplitude * np.sin(w * (self.samples - start + np.arange(frames)))
        if self._truth_on:
            parts = np.concatenate([f[:, :self.mics] for f in (incident, scattered, act)], axis=1).astype(float)
            self._truth.append((self.samples, self._truth_interpolator.process(parts, frames).copy()))
        out = self._out[:frames]
        sim_kernels.record(pressure, self._scale, self._stuck[:self.receivers], self._rec_cols, out)
        if self._reference_col is not None and not self._reference_mic:
            line = np.concatenate([self._reference, primary])
            r = self.mics
            gain = 0.0 if self._dead[r] else self._overdrive[r]
            out[:, self._reference_col] = np.clip(line[:frames] * gain + self._stuck[r], -1.0, 1.0)
            self._reference = line[frames:]
        hiss = np.flatnonzero(self._hiss)
        if hiss.size:  # dead inputs that still read their preamp's noise
            cols = [self._reference_col if h == self.mics else self._mic_cols[h] for h in hiss]
            out[:, cols] += (self._hiss[hiss] * self._rng_hiss.standard_normal((frames, hiss.size))).astype(np.float32)
        self.samples += frames
        return out

    def _fields(self, paths, end, k):
        """Incident primary, scattered primary and actuator fields (k x receivers, Pa) of the k low-rate
        samples that end at history row `end`: one matrix product per group of sources."""
        if k == 0:
            empty = np.zeros((0, self.receivers), np.float32)
            return empty, empty, empty
        act = _hankel_product(self._hist_act, end - paths.actuator_offset - k - paths.actuator_length + 1, k,
                              paths.actuator_length, paths.actuators, self._work)
        prim = _hankel_product(self._hist_primary, end - paths.primary_offset - k - paths.primary_length + 1, k,
                               paths.primary_length, paths.primary, self._work)
        return prim[:, : self.receivers], prim[:, self.receivers:], act

    def _append(self, z, paths):
        """Add the block's low-rate drive to the history, keeping what the paths need."""
        k = z.shape[0]
        A = self.actuators
        keep = paths.history + self._truth_interpolator.history
        if self._hist_act.shape[0] < keep + self._k_max:
            size = 4 * (keep + self._k_max)
            n = min(self._filled, keep)
            act, prim = np.zeros((size, A), np.float32), np.zeros((size, 1), np.float32)
            act[keep - n:keep] = self._hist_act[self._filled - n:self._filled]
            prim[keep - n:keep] = self._hist_primary[self._filled - n:self._filled]
            self._hist_act, self._hist_primary, self._filled = act, prim, keep
        if self._filled + k > self._hist_act.shape[0]:
            self._hist_act[:keep] = self._hist_act[self._filled - keep:self._filled]
            self._hist_primary[:keep] = self._hist_primary[self._filled - keep:self._filled]
            self._filled = keep
        self._hist_act[self._filled:self._filled + k] = z[:, :A]
        self._hist_primary[self._filled:self._filled + k, 0] = z[:, A]
        self._filled += k


def _hankel_product(history, base, k, length, weights, work):
    """Sum over lags of drive history times time-reversed taps, as one matrix product.

    Row i of the Hankel matrix is rows ``base + i ... base + i + length - 1``
    of `history` (time-major, C-contiguous, C channels) flattened: a
    contiguous run of the history, so the matrix is a strided view that one
    copy makes BLAS-ready. `work` (a dict) keeps the buffers between calls.
    """
    C = history.shape[1]
    width = length * C
    key = (width, weights.shape[1])
    if key not in work or work[key][0].shape[0] < k:
        work[key] = (np.zeros((k, width), np.float32), np.zeros((k, weights.shape[1]), np.float32))
    X, out = work[key][0][:k], work[key][1][:k]
    view = np.ndarray((k, width), np.float32, buffer=history, offset=base * C * history.itemsize,
                      strides=(C * history.itemsize, history.itemsize))
    np.copyto(X, view)
    return np.matmul(X, weights, out=out)
