"""`anc-audio run`: the controller on a stream, watched live, evaluated and recorded.

The stream callback is the controller's (one kernel call per block) plus two
integer comparisons for the schedule: control off for ``before_s`` (the
uncontrolled reference), then ramp-in and adaptation until ``duration_s``.
The main thread draws the live table from what the kernel leaves (its log
rows and recorded control-rate signals), reads the simulator's truth taps,
and on Ctrl+C fades out before closing.
"""

import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .backends import events as apply_event
from .backends.loopback import LoopbackBackend
from .backends.sim_paths import PRIMARY_DRIVE
from .backends.stream import CallbackStop, Watchdog, no_stalls
from .control.controller import LOG_FIELDS, NOISE_RMS, Controller, paths
from .control.basis import Basis
from .control.evaluate import Levels, converged_after_s, evaluate, level_span_s
from .control.health import Health, lockin_frequencies, prediction_firs, warning_line
from .control.inputs import InputWatch, fault_lines
from .control.swap import DeadMics
from .files import describe
from .records import Records
from .truth import Truth
from .levels import amplitude_levels
from .signals import Interrupts

EXIT_OK, EXIT_DIVERGED = 0, 3  # after SIGINT or SIGTERM: 128 + the signal's number (130, 143)
QUIET_BLOCKS = 3  # silent blocks kept running (and logged) after the fade-out on Ctrl+C, before closing
EVAL_S = 5.0  # the converged window: the last seconds of the run
SETTLE_S = 1.0  # skipped at the start (filters filling)
RING_MARGIN_S = 60.0  # the rings hold the evaluation's longer window and this much more (the main thread's lag)


@dataclass
class RunResult:
    summary: dict
    per_mic: dict
    controller: object
    exit_code: int
    timeline: dict = field(default_factory=dict)
    records_error: str = None  # why the log folder could not be written
    health: object = None  # the Health comparisons (for the log's columns)
    records: object = None  # the Records that drained the log (its trace for the figure)


@dataclass
class _Run:
    """What one run works with (made by :func:`_set_up`): its arguments, the schedule, the controller and the
    main thread's watchers around it."""
    rig: object
    backend: object
    calibration: object
    duration_s: float
    before_s: float
    after_s: float
    windows: tuple  # ((start_s, end_s) before control, (start_s, end_s) converged)
    kept: tuple  # the window before control in control-rate samples, kept out of the rings (Controller.retain)
    start_block: int  # the block at which control starts
    end_block: int  # the block at which the stream stops
    gate_stream: bool  # the stream may wait for the main thread (a loopback simulator run faster than real time)
    ctl: Controller
    inputs: InputWatch
    basis: Basis
    health: Health
    dead: DeadMics
    records: Records
    truth: object  # the simulator's truth taps (Truth), None on hardware
    script: "_Script"


@dataclass
class _Ending:
    """How the stream went (made by :func:`_stream`): what the summary reports of it."""
    code: int = EXIT_OK  # the exit code: EXIT_OK, EXIT_DIVERGED, or 128 + a signal's number
    stop_s: float = None  # when a signal stopped the run (None: it ran its course)
    stopped_by: dict = None  # {"signal", "at_s"} for the summary, None when no signal stopped it
    retries: list = field(default_factory=list)  # one record of _retry's for each ramp-in after a divergence
    wall_s: float = None  # wall-clock seconds the stream ran
    audio_s: float = None  # seconds of audio the stream ran


def run(rig, backend, calibration, duration_s=40.0, before_s=5.0, step=None, display=True, out_dir=None,
        on_block=None, events=(), after_s=EVAL_S, held=None):
    """Run the controller for `duration_s` seconds on `backend`; evaluate; write the log and figure.

    The steps, each a function below: :func:`_check` the schedule, :func:`_set_up` the controller and its
    watchers, :func:`_stream` (the callback and the main thread's loop), :func:`_evaluation`, :func:`_summary`,
    and :func:`_write` the log folder.

    Parameters
    ----------
    after_s : float
        The converged window, evaluated against the window before control: the last seconds of the run.
    events : sequence of Event, optional
        Changes to the simulated rig (:mod:`anc_audio.backends.events`), loopback simulator only: each is
        applied by this thread at the first block boundary at or after its time, the simulated stream
        held at that boundary meanwhile (its time does not run), so that the change lands on the sample.
    on_block : callable, optional
        ``on_block(controller, indata)`` called in the callback before the kernel, for tests that
        break things (a NaN in the inputs, a step change).
    held : Held, optional
        Holds SIGINT and SIGTERM from the end of the stream on (:class:`~anc_audio.signals.Held`), so
        that the evaluation and the records are written whole; the caller's with-block ends the hold.

    Returns
    -------
    RunResult
    """
    _check(rig, duration_s, before_s, after_s, events)
    s = _set_up(rig, backend, calibration, duration_s, before_s, after_s, step, out_dir, events)
    ending = _stream(s, on_block, display, held)  # with `held`, the signals are held from its end on
    reductions, per_mic = _evaluation(s, ending)
    s.records.drain(final=True)  # the log's last rows, before the summary reads its timings and trace
    summary = _summary(s, ending, reductions, per_mic)
    result = RunResult(summary, per_mic, s.ctl, ending.code, health=s.health, records=s.records)
    if out_dir is not None:
        _write(result, out_dir)
    return result


def _check(rig, duration_s, before_s, after_s, events):
    """Refuse (ControlError, one line naming the option) a schedule that cannot be evaluated: windows before
    control and converged too short, or too short to tell the rig's tones apart, a run too short for both, an
    event after the run's end. Returns nothing."""
    from .errors import ControlError

    if before_s < SETTLE_S + 0.5:
        raise ControlError(f"--before {before_s:g} s is too short: the uncontrolled level is measured from "
                           f"{SETTLE_S:g} s on, over at least half a second")
    if after_s < 0.5:
        raise ControlError(f"--after {after_s:g} s is too short: the converged level is measured over at least "
                           "half a second")
    if duration_s < before_s + after_s + 1.0:
        raise ControlError(f"--duration {duration_s:g} s is too short: control starts after {before_s:g} s and "
                           f"the last {after_s:g} s are the evaluation")
    tones = sorted(rig.control.frequencies)
    window = min(before_s - SETTLE_S, after_s)
    if len(tones) > 1 and min(np.diff(tones)) < 2.0 / window:
        raise ControlError(f"--before / --after: windows of {window:g} s cannot tell tones {min(np.diff(tones)):g} Hz "
                           f"apart (a lock-in over T s resolves 2 / T Hz): give windows of at least "
                           f"{2.0 / min(np.diff(tones)):g} s")
    late = [e for e in events if e.at_s >= duration_s]
    if late:
        raise ControlError(f"--events: the event {late[0].kind} at {late[0].at_s:g} s comes after the "
                           f"run's end ({duration_s:g} s): it would never happen; give a longer --duration or drop it")


def _set_up(rig, backend, calibration, duration_s, before_s, after_s, step, out_dir, events):
    """Build what the run works with: the controller (its log and signals in rings long enough for the
    evaluation), the main thread's watchers (inputs, basis, health, dead mics, records into `out_dir`, the
    simulator's truth) and the events' script; the simulator's own primary switched on. Refuses events
    without the loopback simulator (ControlError). Returns a :class:`_Run`."""
    from .errors import ControlError

    ring_s = min(duration_s + 1.0, max(before_s, after_s) + RING_MARGIN_S)  # a long run's log and signals: rings
    ctl = Controller(rig, paths(calibration), backend.blocksize, record_s=ring_s, step=step,
                     lockin_hz=lockin_frequencies(calibration), predict=prediction_firs(calibration, rig))
    inputs = InputWatch(ctl, calibration)
    basis = Basis(ctl, inputs)
    health = Health(ctl, calibration)
    dead = DeadMics(ctl, calibration)
    records = Records(ctl, health, None if out_dir is None else Path(out_dir))
    # run faster than real time, the simulated stream waits from the block where an inner mic's death holds
    # adaptation until G is identified again without it (as if that took no audio time, and the main thread
    # looked at once); paced or on hardware it runs on, and the paths swap in when ready
    gate_stream = isinstance(backend, LoopbackBackend) and not backend.paced
    fs = backend.samplerate_hz
    start_block = int(round(before_s * fs / backend.blocksize))
    end_block = int(round(duration_s * fs / backend.blocksize))
    windows = ((SETTLE_S, before_s), (duration_s - after_s, duration_s))
    kept = tuple(int(round(t * ctl.rate_hz)) for t in windows[0])  # the window before control, out of the ring
    sim = getattr(backend, "simulator", None)
    truth = None
    if sim is not None:
        sim.after_calibration(calibration)  # a drifting lab as the calibration left it (scene.between_stages)
        if sim.primary_internal:
            if ctl.broadband:  # white noise of the generated drive's RMS (peaks within full scale)
                sim.set_primary("noise", level=PRIMARY_DRIVE * NOISE_RMS)
            else:
                sim.set_primary("tone", rig.control.frequencies)
        truth = Truth(sim, windows, rig.control.frequencies, ctl.evaluation_band_hz, same_window=ctl.tracked)
    if events and (sim is None or not isinstance(backend, LoopbackBackend)):
        raise ControlError("--events: scripted changes need the loopback simulator (backend sim)")
    script = _Script(events, sim, fs, backend.blocksize)
    return _Run(rig, backend, calibration, duration_s, before_s, after_s, windows, kept, start_block, end_block,
                gate_stream, ctl, inputs, basis, health, dead, records, truth, script)


def _callback(s, on_block, stopping):
    """The stream's callback for the run `s` (a :class:`_Run`): the events' hold, `on_block`, the kernel, the
    gate for a dead mic, control switched on at its block, and the stop: at the run's last block, or a few
    silent blocks after the fade-out that the main thread asks for in `stopping` ({"asked", "quiet"}). Real
    time: it allocates nothing and waits only where the script holds the simulated stream."""
    ctl, script, gate_stream, start_block, end_block = s.ctl, s.script, s.gate_stream, s.start_block, s.end_block

    def callback(indata, outdata, frames, time_info, status):
        script.hold_if_due(ctl.block)
        if on_block is not None:
            on_block(ctl, indata)
        ctl.callback(indata, outdata, frames, time_info, status)
        if gate_stream and ctl.dead_input_held():  # the main thread sees it at this block (see DeadMics)
            script.gate()
        if ctl.block == start_block:
            ctl.start_control()
        if stopping["asked"] and ctl.silent:  # a few silent blocks after the fade, logged as "stopped"
            stopping["quiet"] += 1
            if stopping["quiet"] > QUIET_BLOCKS:
                raise CallbackStop
        if ctl.block >= end_block:
            raise CallbackStop

    return callback


def _stream(s, on_block, display, held):
    """Run the stream of the run `s` (a :class:`_Run`) to its end, the main thread watching it (:func:`_watch`)
    and drawing the live table if `display`; SIGINT and SIGTERM fade it out (:class:`~anc_audio.signals.Interrupts`),
    then are held by `held` from the stream's end on. Then the last look at what the stream left. Returns an
    :class:`_Ending`."""
    done = threading.Event()
    stopping = {"asked": False, "quiet": 0}
    callback = _callback(s, on_block, stopping)
    ending = _Ending()
    live = _Live(s.ctl, s.calibration, s.windows, s.inputs, s.health) if display else None
    t0 = time.perf_counter()
    stream = s.backend.stream(callback, finished_callback=done.set)
    try:
        with Interrupts(then=held) as interrupts, no_stalls(), stream:
            watchdog = Watchdog(stream)
            print(f"{s.rig.name}: running {s.duration_s:g} s, control from {s.before_s:g} s; Ctrl+C fades the "
                  "loudspeakers out and stops", file=sys.stderr, flush=True)
            if live:
                live.start()
            try:
                while not watchdog.wait(done, 0.01 if s.script.pending else 0.1):
                    _watch(s, ending, stopping, interrupts, watchdog, live)
            finally:
                s.script.release()
    finally:
        if live:
            live.close()
    ending.wall_s = time.perf_counter() - t0
    _look(s)
    if s.truth:
        s.truth.pull()
    if s.ctl.diverged:
        ending.code = EXIT_DIVERGED
    ending.audio_s = s.ctl.block * s.ctl.block_s
    return ending


def _watch(s, ending, stopping, interrupts, watchdog, live):
    """One turn of the main thread's loop while the stream of the run `s` runs: the events due applied, a first
    signal's fade-out asked for (`stopping`, and the signal noted in `ending`), a look at the kernel's watch
    (:func:`_look`), a ramp-in again after a divergence (noted in `ending`), the paths swapped for dead mics,
    a gated stream let go on, the truth pulled, the live table redrawn. Returns nothing."""
    ctl, script = s.ctl, s.script
    if script.apply_due(ctl.block * ctl.block_s):
        watchdog.touch()
    if interrupts.requested and not stopping["asked"]:
        # Ctrl+C or SIGTERM: fade the loudspeakers out while the stream still runs, then close
        ending.stop_s = ctl.block * ctl.block_s
        ctl.stop()
        stopping["asked"] = True
        ending.code = 128 + interrupts.signum
        ending.stopped_by = {"signal": signal.Signals(interrupts.signum).name, "at_s": ending.stop_s}
    _look(s)
    if ctl.can_retry():
        ending.retries.append(_retry(ctl, s.rig))
    s.dead.update(s.inputs)
    if script.gated:
        watchdog.touch()
        if s.dead.busy is None:  # nothing (more) to identify: the stream goes on
            script.ungate()
    if s.truth:
        s.truth.pull()
    if live:
        live.update()


def _look(s):
    """The main thread's look at the kernel's watch: faults, what control can work from, then the health
    (without the faulty inputs); the log's new rows drained, the window before control kept."""
    s.inputs.poll()
    line = s.basis.update()
    if line:
        print(f"{s.rig.name}: {line}", file=sys.stderr, flush=True)
    for w in s.health.poll(exclude=s.inputs.faulty()):
        print(warning_line(s.rig.name, w), file=sys.stderr, flush=True)
    s.records.drain()
    s.ctl.retain(*s.kept)


def _evaluation(s, ending):
    """The run's evaluation: the window before control against the converged one (the run's last `after_s`
    seconds, or those before a signal stopped it), with the truth where the simulator has it and the run ended
    well; whether the measured and estimated figures can be trusted, and the per-mic levels in dB. Takes the
    :class:`_Run` and the :class:`_Ending`; returns (reductions, per_mic), two dicts, empty when the run
    stopped before control had run half a second."""
    rig, ctl, truth, windows = s.rig, s.ctl, s.truth, s.windows
    end_s = ending.audio_s if ending.stop_s is None else ending.stop_s
    after = (max(end_s - s.after_s, s.before_s), end_s) if ending.stop_s is not None else windows[1]
    if after[1] - after[0] >= 0.5:
        reductions, per_mic = evaluate(ctl, s.calibration, windows[0], after,
                                       truth.levels() if truth and ending.code == EXIT_OK else None)
    else:  # stopped before control ran long enough to say anything
        reductions, per_mic = {}, {}
    if reductions:
        reductions.update(measured_reliability(s.inputs.faults, s.health.warnings, windows[0], after,
                                               dropped=s.dead.changes))
        _without_basis(reductions, s.basis.during(*after), truth.primary_drop_db() if truth else None)
        if "measured_mean" not in reductions:  # an internal reference: nothing measured to vouch for
            for k in ("measured_reliable", "measured_unreliable_because"):
                reductions.pop(k)
    for k in ("scattered_before", "scattered_after"):  # the levels, in dB SPL where the mics' sensitivities are known
        if k in per_mic:
            per_mic[f"{k}_level"], unit = amplitude_levels(per_mic[k], rig, rig.channels.outer, peak=not ctl.broadband)
            per_mic["level_unit"] = unit
    return reductions, per_mic


def _summary(s, ending, reductions, per_mic):
    """The run's summary (what --json writes and report.print_run prints), from the :class:`_Run`, its
    :class:`_Ending` and the evaluation's `reductions` and `per_mic`, once the records are drained to the end
    (their callback timings and trace). Returns the dict (without "log" and "figure": :func:`_write` adds them)."""
    rig, ctl, records, code = s.rig, s.ctl, s.records, ending.code
    cb_mean, cb_p99, cb_max = records.callback_ms()
    return {
        "name": rig.name, "frequency_hz": rig.control.frequency_hz, "reference": rig.control.reference,
        "reference_source": rig.control.source, "tracked_hz": ctl.tracked_hz,
        "band_hz": list(ctl.band_hz) if ctl.broadband else None,
        "reduction_db": {k: v for k, v in reductions.items() if k != "tones"},
        "tones": reductions.get("tones"),  # several tones: {frequency_hz, measured_mean, ...} each
        "per_mic": {k: v if isinstance(v, str) else np.round(v, 6).tolist() for k, v in per_mic.items()},
        "converged_after_s": _converged(ctl, records, s.before_s, code, ending.stop_s),
        "xruns": int(ctl.xruns),
        "callback": {"mean_ms": cb_mean, "p99_ms": cb_p99, "max_ms": cb_max, "block_ms": 1e3 * ctl.block_s},
        "log_blocks_lost": records.lost,
        "diverged": bool(ctl.diverged), "reason": ctl.reason, "state": ctl.mode, "retries": ending.retries,
        "step": ctl.step, "audio_seconds": ending.audio_s, "wall_seconds": ending.wall_s,
        "backend": getattr(s.backend, "name", type(s.backend).__name__),
        "stopped_by": ending.stopped_by,
        "events": s.script.applied,
        "faults": s.inputs.faults,
        "health": s.health.summary(),
        "path_changes": s.dead.changes,
        "holds": s.basis.holds,
        "temperature_c": s.calibration.temperature_c,  # the air the paths were made for (after --temperature)
    }


def _write(result, out_dir):
    """The run's log folder `out_dir`: log.csv and the figure (:func:`write_records`), their paths in the
    summary's "log" and "figure". A folder that cannot be written leaves them None and says why in
    `result.records_error`, for the caller to write the summary and --json all the same. Returns nothing."""
    try:
        write_records(result, Path(out_dir))
    except OSError as exc:  # the summary and --json still get written by the caller
        result.records.discard()
        result.summary["log"] = result.summary["figure"] = None
        result.records_error = f"{out_dir}: cannot write the log and the figure: {describe(exc)}"


TRUTH_DROP_DB = 40.0  # the primary's scattered field this far under its level before control: nothing to reduce


def _without_basis(reductions, holds, drop_db):
    """Figures that divide by nothing become None (JSON null), with why: the estimated reduction of a window
    in which control was held for want of anything to work from (its estimate reads dead mics or a lost
    tone), the measured one where the reference input it is read against was lost, and the truth where the
    primary's own scattered field fell TRUTH_DROP_DB from before control (the primary off, or gone out of the
    band)."""
    for what, lost in (("estimated", ("inner", "reference", "tone")), ("measured", ("reference",))):
        held = [h for h in holds if h["lost"] in lost]
        if not held or f"{what}_mean" not in reductions:
            continue
        for k in (f"{what}_mean", f"{what}_min"):
            if k in reductions:
                reductions[k] = None
        why = f"control held from {held[0]['time_s']:.1f} s ({held[0]['why']})"
        old = reductions.get(f"{what}_unreliable_because")
        reductions[f"{what}_reliable"] = False
        reductions[f"{what}_unreliable_because"] = f"{old}; {why}" if old else why
    if drop_db is not None and drop_db > TRUTH_DROP_DB and reductions.get("truth_mean") is not None:
        reductions["truth_mean"] = reductions["truth_min"] = None
        drop = f"{drop_db:.0f} dB" if drop_db < 100 else "more than 100 dB"
        reductions["truth_null_because"] = (f"the primary's scattered field in the last window is {drop} "
                                            "under its level before control (the primary off, or out of the band): "
                                            "nothing to reduce")


def _converged(ctl, records, before_s, code, stop_s):
    """Seconds of control until the estimate settled; None (JSON null) when it did not: the loop diverged, control
    was held at the end, or the run stopped before control had run long enough to tell."""
    if (code == EXIT_DIVERGED or ctl.diverged or ctl.suspended is not None
            or (stop_s is not None and stop_s < before_s + 1.0)):
        return None
    value = converged_after_s(*records.trace(), before_s, level_span_s(ctl))
    return value if np.isfinite(value) else None


def _retry(ctl, rig):
    """Ramp the controller in again after a divergence of the preconditioned FELMS (Controller.retry); says so
    on stderr and returns the record for the summary's ``retries``."""
    from .control.controller import BAND_DELTA, PRECONDITION_DELTA

    at, reason = ctl.block * ctl.block_s, ctl.reason
    ctl.retry()
    delta = ctl.delta_scale * (BAND_DELTA if ctl.broadband else PRECONDITION_DELTA)
    print(f"{rig.name}: the controller diverged ({reason}); W was zeroed and the loudspeakers faded out; at "
          f"{at:.1f} s it ramps in again, the modes of H weaker than {delta:g} of the strongest left alone",
          file=sys.stderr, flush=True)
    return {"time_s": round(at, 3), "reason": reason, "delta_relative": delta}


def measured_reliability(faults, warnings, *windows, dropped=()):
    """Whether the measured reduction (from the outer mics' readings) and the estimated one (from the inner
    mics' and the reference's) mean anything: not when one of those inputs was faulty in a window (before
    control, converged), nor, for the measured one, once the rig no longer matched its calibration (a health
    warning): the field with the body removed that it subtracts is then stale. ``measured_reliable``,
    ``estimated_reliable`` and why not. An inner mic `dropped` from G (the path changes) no longer counts from
    its change on."""
    def during(f, end=None):
        return any(f["time_s"] < b and (end is None or end > a) for a, b in windows)

    def left_out(f):  # when the estimate stopped reading this inner mic (None: it did not)
        return next((c["time_s"] for c in dropped if f["role"] == "inner" and f["channel"] in c["dropped_inner"]
                     and c["time_s"] >= f["time_s"]), None)

    def end(f):
        ends = [t for t in (f.get("until_s"), left_out(f)) if t is not None]
        return min(ends) if ends else None

    out = {}
    for name, roles in (("measured", ("outer",)), ("estimated", ("inner", "reference"))):
        why = fault_lines([f for f in faults if f["role"] in roles and during(f, end(f))], until=False)
        stale = [w for w in warnings if during(w, w["until_s"])]
        if name == "measured" and stale:
            off = ", ".join(f"{w['group']} {w['mismatch_db']:+.1f} dB" for w in stale)
            why.append(f"the rig no longer matches its calibration from {min(w['time_s'] for w in stale):.1f} s "
                       f"(mismatch {off}; {stale[0]['cause'].split(':')[0]})")
        out[f"{name}_reliable"] = not why
        out[f"{name}_unreliable_because"] = "; ".join(why) or None
    return out


class _Script:
    """Scripted changes to a simulated rig, applied by the main thread at the block they are due.

    The stream's thread holds at the start of that block (:meth:`hold_if_due`) until the main thread
    has applied them (:meth:`apply_due`): the simulation's time does not run meanwhile, so each change
    lands on its block's first sample, however fast the simulation runs.
    """

    def __init__(self, events, sim, fs, blocksize):
        self.pending = sorted(events, key=lambda e: e.at_s)
        self.sim, self.fs, self.blocksize = sim, fs, blocksize
        self.applied = []
        if self.pending:
            apply_event.prepare(self.pending, sim)  # a moved body's scene now, not while the stream runs
        self._block = self._next_block()
        self._held, self._go = threading.Event(), threading.Event()
        self._gate = threading.Event()  # cleared: the stream waits at its next block (see gate)
        self._gate.set()

    def _next_block(self):
        return int(np.ceil(self.pending[0].at_s * self.fs / self.blocksize - 1e-9)) if self.pending else None

    @property
    def gated(self):
        return not self._gate.is_set()

    def gate(self):
        """Hold the stream at its next block until :meth:`ungate` (main thread: work that must take no audio
        time, in a simulation that runs faster than real time)."""
        self._gate.clear()

    def ungate(self):
        self._gate.set()

    def hold_if_due(self, block):
        """In the stream's thread, before block `block`: wait while the events due are applied, or while
        the stream is gated."""
        self._gate.wait()
        if self._block is not None and block >= self._block:
            self._held.set()
            self._go.wait()
            self._go.clear()

    def apply_due(self, now_s):
        """In the main thread: apply what is due if the stream holds for it; True when it did."""
        if not self._held.is_set():
            return False
        while self.pending and self.pending[0].at_s <= now_s + 1e-9:
            event = self.pending.pop(0)
            apply_event.apply(self.sim, event)
            self.applied.append({**event.summary(), "applied_at_s": now_s})
        self._block = self._next_block()
        self._held.clear()
        self._go.set()
        return True

    def release(self):
        """Never leave the stream held (closing a held stream would wait for it for ever)."""
        self._block = None
        self._go.set()
        self._gate.set()


def write_records(result, folder):
    """The end of the run's records: log.csv put in place (written as the run went: :mod:`~anc_audio.records`)
    and the figure."""
    from .figures import run_figure

    records = result.records
    if records.error:
        raise OSError(records.error[0], records.error[1])
    result.summary["log"] = str(records.finish())
    result.summary["figure"] = str(run_figure(result, folder / "run.png"))


def output_peak_line(peaks, actuators, limit):
    """The live table's line on the loudspeakers: the loudest one in the last block (its number, output channel
    and peak) against the output limit, in dB re full scale; "AT THE LIMIT" once the limit clips it."""
    lim = f"the limit {20 * np.log10(limit):.1f} dBFS"
    a = int(np.argmax(peaks)) if len(peaks) else -1
    if a < 0 or not peaks[a] > 0.0:
        return f"loudspeakers silent ({lim})"
    line = f"loudest loudspeaker {a + 1} (output {actuators[a]}): peak {20 * np.log10(peaks[a]):.1f} dBFS of {lim}"
    return line + (" - AT THE LIMIT" if peaks[a] >= limit else "")


class _Live:
    """The live terminal table (rich), redrawn a few times a second from the kernel's log and recordings."""

    def __init__(self, ctl, calibration, windows, inputs, health):
        self.ctl, self.windows, self.inputs, self.health = ctl, windows, inputs, health
        self.levels = Levels(ctl, calibration)
        self.before = None
        self.live = None

    def start(self):
        from rich.live import Live

        self.live = Live(self._table(), refresh_per_second=4, transient=False)
        self.live.start()

    def update(self):
        if self.live:
            self.live.update(self._table())

    def close(self):
        if self.live:
            self.live.update(self._table())
            self.live.stop()
            print()

    def _levels(self):
        ctl = self.ctl
        n = int(ctl.rec_pos[0])
        if n < ctl.rate_hz:
            return None
        E, S, _ = self.levels.window(n - int(ctl.rate_hz), n)
        if self.before is None and n / ctl.rate_hz >= self.windows[0][1]:
            self.before = (E, S)
        return E, S

    def _table(self):
        from rich.table import Table

        ctl = self.ctl
        last = max(ctl.block - 1, 0) % ctl.log.shape[0]  # (rings)
        row = ctl.log[last]
        load = 100 * ctl.callback_s[last] / ctl.block_s if ctl.block else 0.0
        title = (f"{ctl.rig.name}  t = {ctl.block * ctl.block_s:5.1f} s  state: {ctl.mode}"
                 f"{' (' + ctl.reason + ')' if ctl.reason else ''}  load {load:4.1f} %  xruns {ctl.xruns}  "
                 f"|W| {np.sqrt(row[LOG_FIELDS.index('w_norm2')]):.3g}")
        title += "\n" + output_peak_line(ctl.peaks, ctl.rig.channels.actuators, ctl.settings.output_limit)
        faults = self.inputs.active()
        if faults:
            title += "\nfaults: " + ", ".join(faults)
        if self.health.history:
            _, inner, outer = self.health.history[-1]
            title += f"\ncalibration's health: mismatch inner {inner:.0f} dB, outer {outer:.0f} dB"
            if self.health.open():
                title += " - NO LONGER MATCHES THE RIG"
        t = Table(title=title)
        outer = ctl.rig.channels.outer
        _, unit = amplitude_levels(np.ones(len(outer)), ctl.rig, outer, peak=not ctl.broadband)
        for col in ("outer mic", f"estimated ({unit})", f"measured scattered ({unit})", "reduction (dB)"):
            t.add_column(col, justify="right")
        lv = self._levels()
        if lv is None:
            return t
        E, S = lv
        e_db, _ = amplitude_levels(np.abs(E) + 1e-300, ctl.rig, outer, peak=not ctl.broadband)
        s_db, _ = amplitude_levels(np.abs(S) + 1e-300, ctl.rig, outer, peak=not ctl.broadband)
        for m in range(len(E)):
            red = ""
            if self.before is not None and ctl.block * ctl.block_s > self.windows[0][1] + 1:
                red = f"{20 * np.log10(abs(self.before[1][m]) / max(abs(S[m]), 1e-300)):.1f}"
            t.add_row(f"{m + 1} (input {outer[m]})", f"{e_db[m]:.1f}", f"{s_db[m]:.1f}", red)
        return t
