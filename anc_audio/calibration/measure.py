"""Calibration takes (paper section 4.2): sweeps out, every input in, quality gates, FRFs.

One stage (body present or removed) is a noise take (silence, for the noise
floor of every FRF), then one exponential sweep per source (each actuator,
then the primary), in turn or interleaved. Every take goes through the
backend's block callback (:func:`~anc_audio.backends.stream.playrec`), so the
FRFs hold everything the controller will see: converters, stream buffering,
loudspeakers, air, mics. Quality gates per take: an xrun means a retake; an
input at or above -1 dBFS means a retake 6 dB lower (then a refusal); a mic
whose SNR stays under ``calibration.snr_min_db`` is refused by name.

A primary source that anc-audio does not drive (no ``channels.primary``) is
measured against the reference input instead (H1 estimate while it plays
noise; on the simulator the backend switches it, on hardware the user does).
"""

import time
from dataclasses import dataclass, field

import numpy as np

from ..backends.stream import clean_take
from ..dsp.spectral import aligned_response
from ..dsp.sweep import deconvolve, exponential_sweep, spectrum
from ..errors import CalibrationError

CLIP_DBFS = -1.0
LEVEL_STEP_DB = 6.0
PRE_S = 0.03  # IR window start before the sweep's time zero (the band limit rings both ways)
STAGES = ("present", "removed")  # what every calibration has
REPEAT = "present_again"  # A-B-A's repeat of the first stage, measured last (calibration.drift)


@dataclass
class Emitter:
    """What a calibration sweeps in turn: an actuator, or the primary (its "emitters", as SOFA says)."""

    name: str
    output: object  # 0-based device output, or None (primary measured against the reference)
    primary: bool = False


@dataclass
class Stage:
    """What one stage measured.

    Attributes
    ----------
    frf : ndarray (F, mics, sources) complex
        Recorded full scale per full scale of drive; mics are the inner then
        the outer mics, sources the actuators then the primary.
    noise : ndarray (F, mics, sources)
        Noise floor of each FRF (same units); NaN where not measured.
    reference_frf, reference_noise : ndarray (F, sources), or None
        The same of the reference mic of an acoustic reference (the
        loudspeakers' feedback into it); None for an electric reference.
    """

    stage: str
    frequencies: np.ndarray
    frf: np.ndarray
    noise: np.ndarray
    levels_dbfs: np.ndarray
    recordings: dict = field(default_factory=dict)
    round_trip_s: float = float("nan")
    measurement_seconds: float = 0.0
    wall_seconds: float = 0.0
    notes: list = field(default_factory=list)
    reference_frf: np.ndarray = None
    reference_noise: np.ndarray = None

    def with_reference(self, name="frf"):
        """The FRFs (`name` 'frf') or noise floors ('noise') with an acoustic reference's mic as the last
        receiver, as they were measured (and as SOFA and WAV carry them)."""
        rows, ref = getattr(self, name), getattr(self, f"reference_{name}")
        return rows if ref is None else np.concatenate([rows, ref[:, None, :]], axis=1)

    def set_reference_apart(self):
        """Measured (or read) with the reference mic as the last receiver: its row becomes the reference's."""
        self.reference_frf, self.reference_noise = self.frf[:, -1].copy(), self.noise[:, -1].copy()
        self.frf, self.noise = self.frf[:, :-1].copy(), self.noise[:, :-1].copy()

    @property
    def snr_db(self):
        """SNR of every FRF, dB: -inf where a mic reads a flat zero."""
        with np.errstate(divide="ignore", invalid="ignore"):
            snr = 20 * np.log10(np.abs(self.frf) / self.noise)
        return np.where(np.isnan(snr) & ~np.isnan(self.noise), -np.inf, snr)


def stage_names(stages):
    """The stored names of the stages that ``calibration.stages`` `stages` measures, in their order: present,
    removed, and for A-B-A present_again."""
    return STAGES + ((REPEAT,) if len(stages) == 3 else ())


def sources(rig):
    """The calibration sources of a rig: its actuators, then the primary."""
    ch = rig.channels
    out = [Emitter(f"actuator {i + 1} (output {c})", c - 1) for i, c in enumerate(ch.actuators)]
    out.append(Emitter("primary" + (f" (output {ch.primary})" if ch.primary else " (against the reference)"),
                      None if ch.primary is None else ch.primary - 1, primary=True))
    return out


def frequency_grid(rig):
    """Calibration frequencies: the band on a grid of ``calibration.frequency_step_hz``, the control tones included."""
    cal = rig.calibration
    step = cal.frequency_step_hz
    grid = np.arange(np.ceil(cal.band_hz[0] / step), np.floor(cal.band_hz[1] / step) + 1) * step
    return np.unique(np.r_[grid, list(rig.control.frequencies)])


class Measurement:
    """Runs the takes of a rig's stages on a backend.

    Parameters
    ----------
    rig : Rig
    backend : Backend
    prompt : callable
        ``prompt(message)`` asks the user to do something on hardware and waits.
    progress : callable, optional
        ``progress(stage, done, total, name)`` after every take.
    """

    def __init__(self, rig, backend, prompt, progress=None):
        self.rig = rig
        self.backend = backend
        self.prompt = prompt
        self.progress = progress
        cal = rig.calibration
        self.rate = backend.samplerate_hz
        self.f1, self.f2 = cal.band_hz[0] / np.sqrt(2), cal.band_hz[1] * np.sqrt(2)
        self.frequencies = frequency_grid(rig)
        ch = rig.channels
        self.ref_col = None if ch.reference is None else ch.reference - 1
        # the inputs whose FRFs are measured: the mics, then an acoustic reference's mic (its paths from the
        # loudspeakers are the feedback the controller removes from it)
        self.acoustic = rig.control.source == "acoustic"
        self.mic_channels = list(ch.inner + ch.outer) + ([ch.reference] if self.acoustic else [])
        self.mic_cols = np.array(self.mic_channels) - 1
        self.sources = sources(rig)
        self.window = int(round(cal.window_s * self.rate))
        self.pre = int(round(PRE_S * self.rate))
        self.tail = int(round(cal.tail_s * self.rate))
        self.simulator = getattr(backend, "simulator", None)

    def planned_bytes(self):
        """About how many bytes one stage keeps: the recordings of its takes (with ``keep_raw``), its FRFs."""
        cal = self.rig.calibration
        n = int(round(cal.sweep_s * self.rate)) + self.tail  # a sweep's take (the noise take too)
        swept = sum(s.output is not None for s in self.sources)
        frames = n * (1 + swept)
        if cal.method == "interleaved" and swept > 1:
            frames = n + n + (self.window + self.pre) * (swept - 1)
        if self.sources[-1].output is None and self.ref_col is not None:  # the primary against the reference
            frames += 4 * int(round(cal.sweep_s * self.rate)) + self.rate
        frf = len(self.frequencies) * len(self.mic_cols) * len(self.sources) * (16 + 8)
        return (frames * self.backend.inputs * 4 if cal.keep_raw else 0) + frf

    # ------------------------------------------------------------ one stage
    def stage(self, stage):
        """Measure one stage ('present' or 'removed'); returns a :class:`Stage`."""
        t0 = time.perf_counter()
        self._set_body(stage)
        cal = self.rig.calibration
        S, F, M = len(self.sources), len(self.frequencies), len(self.mic_cols)
        frf = np.zeros((F, M, S), complex)
        noise = np.full((F, M, S), np.nan)
        levels = np.full(S, np.nan)
        out = Stage(stage, self.frequencies, frf, noise, levels)
        swept = [i for i, s in enumerate(self.sources) if s.output is not None]
        sweep = self.sweep()
        self._primary("off")
        if self.simulator is None and self.sources[-1].output is None:  # a primary that anc-audio does not drive
            self.prompt("Switch the primary source off (the sweeps must not hear it), then press Enter")
        total = len(swept) + 2
        # noise floor of the FRFs: a silent take, as if divided by the nominal sweep
        silence = np.zeros((len(sweep) + self.tail, self.backend.outputs), np.float32)
        rec = self._take(out, "noise", silence)
        floor = np.abs(self.frf(rec[:, self.mic_cols], sweep))
        self._report(stage, 1, total, "noise")
        if cal.method == "interleaved" and len(swept) > 1:
            self._interleaved(out, swept, sweep, floor, stage, total)
        else:
            for n, i in enumerate(swept):
                src = self.sources[i]
                rec, gain = self._swept_take(out, src.name, [src.output], sweep)
                frf[:, :, i] = self.frf(rec[:, self.mic_cols], sweep * gain)
                noise[:, :, i] = floor / gain
                levels[i] = cal.level_dbfs + 20 * np.log10(gain)
                if src.primary and self.ref_col is not None and not self.acoustic:
                    out.round_trip_s = self._round_trip(rec, sweep * gain)
                self._report(stage, n + 2, total, src.name)
        if self.sources[-1].output is None:
            self._primary_against_reference(out)
        self._report(stage, total, total, "primary")
        self._check_mics(out)
        if self.acoustic:  # the reference mic's row kept beside the mics'
            out.set_reference_apart()
        out.wall_seconds = time.perf_counter() - t0
        return out

    def _interleaved(self, out, swept, sweep, floor, stage, total):
        """All swept sources in one take, each sweep `window` later than the previous one."""
        step = self.window + self.pre
        signal = np.zeros((len(sweep) + step * (len(swept) - 1), self.backend.outputs))
        for n, i in enumerate(swept):
            signal[n * step:n * step + len(sweep), self.sources[i].output] = sweep
        rec, gain = self._swept_take(out, "interleaved sweeps", None, signal)
        ir = deconvolve(rec[:, self.mic_cols], sweep * gain, self.rate, self.f1, self.f2)
        for n, i in enumerate(swept):
            out.frf[:, :, i] = self._window_spectra(ir, n * step)
            out.noise[:, :, i] = floor / gain
            out.levels_dbfs[i] = self.rig.calibration.level_dbfs + 20 * np.log10(gain)
        if self.sources[-1].output is not None and self.ref_col is not None and not self.acoustic:
            out.round_trip_s = self._round_trip(rec, sweep * gain, swept.index(len(self.sources) - 1) * step)
        self._report(stage, total - 1, total, "interleaved sweeps")

    # ------------------------------------------------------------- takes
    def _swept_take(self, out, name, outputs, sweep_or_signal):
        """A take with clipping and xrun gates; returns (recording, gain applied to the drive)."""
        cal = self.rig.calibration
        gain = 1.0
        for attempt in range(cal.retakes + 1):
            if outputs is None:
                signal = (sweep_or_signal * gain).astype(np.float32)
            else:
                signal = np.zeros((len(sweep_or_signal), self.backend.outputs), np.float32)
                signal[:, outputs[0]] = sweep_or_signal * gain
            rec = self._take(out, name, np.concatenate([signal, np.zeros((self.tail, signal.shape[1]),
                                                                          np.float32)]))
            peak = np.abs(rec).max(axis=0)
            clipped = np.flatnonzero(peak >= 10 ** (CLIP_DBFS / 20))
            if clipped.size == 0:
                return rec, gain
            level = cal.level_dbfs + 20 * np.log10(gain)
            if attempt == cal.retakes:
                ch = ", ".join(str(c + 1) for c in clipped)
                raise CalibrationError(f"take {name!r}: input {ch} clips (peak at or above {CLIP_DBFS:g} dBFS) even "
                                       f"with the sweep at {level:.0f} dBFS RMS: lower the preamp gain of input {ch}")
            out.notes.append(f"{out.stage}/{name}: input {clipped[0] + 1} clipped at {level:.0f} dBFS, "
                             f"retaken {LEVEL_STEP_DB:g} dB lower")
            gain *= 10 ** (-LEVEL_STEP_DB / 20)
        raise AssertionError("unreachable")

    def _take(self, out, name, signal):
        """Play and record, retaking after an xrun (each one in the stage's notes)."""
        cal = self.rig.calibration

        def noted(what):
            out.measurement_seconds += len(signal) / self.rate
            out.notes.append(f"{out.stage}/{name}: {what}, retaken")

        if self.simulator is not None:
            self.simulator.drift_to_now()  # a drifting lab's air and gains as this take starts
        recording = clean_take(self.backend, signal, cal.retakes, name, noted)
        out.measurement_seconds += len(signal) / self.rate
        if cal.keep_raw:
            out.recordings[name] = recording
        return recording

    def sweep(self):
        """The exponential sweep every source gets (before a retake lowers it)."""
        cal = self.rig.calibration
        return exponential_sweep(self.f1, self.f2, cal.sweep_s, self.rate, cal.level_dbfs)

    def frf(self, y, sweep):
        """FRFs of the mics' recordings `y` (frames x mics) from a take of one `sweep` (or of silence, for the
        noise floor): the impulse responses deconvolved, then windowed (:meth:`_window_spectra`). The
        loudspeaker's harmonic distortion lands at negative times (the k-th harmonic L ln k before the linear
        response, L the sweep's time per e-fold of frequency) and is windowed away with the noise outside the
        window; the spectrum of the whole take over the drive's would keep both."""
        ir = deconvolve(y, sweep, self.rate, self.f1, self.f2)
        return self._window_spectra(ir, 0)

    def _window_spectra(self, ir, start):
        """FRFs at the calibration frequencies from the IR window that starts `pre` before `start`
        (time zero at `start`: where that source's sweep began)."""
        return spectrum(ir, start - self.pre, self.window, self.frequencies, self.rate, origin=start)

    def _round_trip(self, rec, sweep, start=0):
        """Seconds from the sweep that began at sample `start` to its peak on the reference input."""
        ref = np.roll(deconvolve(rec[:, [self.ref_col]], sweep, self.rate, self.f1, self.f2)[:, 0], -start)
        return float(np.argmax(np.abs(ref[: len(ref) // 2])) / self.rate)

    def _primary_against_reference(self, out):
        """H1 = S_xy / S_xx of every mic against the reference input, while the primary plays noise."""
        i = len(self.sources) - 1
        if self.ref_col is None:
            out.notes.append(f"{out.stage}/primary: no output and no reference input: not measured (no validation)")
            return
        if self.acoustic:
            out.notes.append(f"{out.stage}/primary: against the acoustic reference's mic, which the body scatters "
                             "too: the primary's scattered field (validation, evaluation) is off by that, the "
                             "control is not (give the primary an output for exact figures)")
        if self.simulator is not None:
            self._primary("noise")
        else:
            self.prompt("Switch the primary source on (broadband noise), then press Enter")
        cal = self.rig.calibration
        seg = int(round(self.rate / cal.frequency_step_hz))
        n = max(int(round(4 * cal.sweep_s * self.rate)) // seg, 8) * seg
        rec = self._take(out, "primary", np.zeros((n, self.backend.outputs), np.float32))
        self._primary("off")
        if self.simulator is None:
            self.prompt("Switch the primary source off, then press Enter")
        x = rec[:, self.ref_col].astype(float)
        y = rec[:, self.mic_cols].astype(float)
        # each mic's segments aligned on its path's bulk delay: unaligned, a Hann segment of 0.1 s reads a
        # path 15 ms late 14 % low, and the scattered field (present minus removed) inherits that error
        out.frf[:, :, i], _ = aligned_response(y, x, self.frequencies, self.rate, seg)
        out.levels_dbfs[i] = 20 * np.log10(np.sqrt(np.mean(x**2)) + 1e-300)

    def _check_mics(self, out):
        """Refuse a stage where a mic hears no source above the noise (a dead or unplugged mic)."""
        snr = out.snr_db[:, :, [i for i, s in enumerate(self.sources) if not np.all(np.isnan(out.noise[:, :, i]))]]
        if snr.size == 0:
            return
        best = np.max(np.median(snr, axis=0), axis=1)  # per mic: its best source, median over the band
        thr = self.rig.calibration.snr_min_db
        for m in np.flatnonzero(~(best >= thr)):
            raise CalibrationError(f"stage {out.stage}: input {self.mic_channels[m]} (a mic) has an SNR of "
                                   f"{best[m]:.1f} dB, under {thr:g} dB: is it dead or unplugged?")

    # ------------------------------------------------------ the rig around
    def _set_body(self, stage):
        if self.simulator is not None:
            if stage != "removed":  # present, or present again (A-B-A)
                self.simulator.insert_body()
            else:
                self.simulator.remove_body()
        else:
            self.prompt("Remove the body, then press Enter" if stage == "removed" else
                        "Put the body in place, then press Enter")

    def restore(self):
        """Leave the rig as a run expects it: the body in place, the simulator's own primary on."""
        if self.simulator is not None:
            self.simulator.hold_lab()  # a drifting lab's clock stops at the last take: the run's air
            self.simulator.insert_body()
            self._primary("tone")

    def finish(self):
        """After the stages: on hardware, a primary that anc-audio does not drive is switched on again (asked)."""
        if self.simulator is None and self.sources[-1].output is None:
            self.prompt("Switch the primary source on again for the run, then press Enter")

    def _primary(self, kind):
        if self.simulator is not None and self.simulator.primary_internal:
            from ..backends.simulator import PRIMARY_DRIVE

            self.simulator.set_primary(kind, level=PRIMARY_DRIVE / 2 if kind == "noise" else PRIMARY_DRIVE)

    def _report(self, stage, done, total, name):
        if self.progress:
            self.progress(stage, done, total, name)
