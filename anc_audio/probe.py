"""``anc-audio probe RIG``: the pre-flight a lab does before it calibrates (docs/design.md 11).

Three steps, every one through the rig's backend and its block callback:

1. **Inputs.** A silent take: every device input's RMS and peak (dBFS, RMS re a
   full scale of 1, so that a full-scale sine reads -3 dBFS), its noise floor in the
   calibration band, and dB SPL where the mic's sensitivity is known
   (``device.mic_sensitivity``). An input that reads a flat zero, or sits
   DEAD_DB under the median of the rig's mics, is ``dead``; a flat nonzero one
   is ``stuck``; one at or near full scale is ``clipping``.
2. **Wiring.** A short exponential sweep on each output the rig uses, in turn;
   every input's impulse response deconvolved. An input *answers* an output when
   the response stands ANSWER_DB above its noise; its *delay* is the top of the
   first lobe that reaches ONSET of the response's peak (the direct sound; for a
   loopback, its pure delay), its *polarity* that lobe's sign. The inputs heard
   within FIRST_S of the earliest hear the output *first*. Where the rig has a
   scene (positions), each output's first input is compared with what the rig
   says (an actuator's nearest mics, the primary's reference loopback), and a
   mismatch is named with the actuator whose place its delays to every mic fit
   best (a swapped cable); a mic whose delays fit another mic's place is named
   too, and one whose polarity is the opposite of the others' at every output.
   The round trip (output to input, converters and buffers) comes from the
   reference's loopback, else from the first arrivals less the distances over
   the speed of sound; without either, the earliest arrival bounds it.
3. **Sensitivity** (``--calibrator DB``): a sound calibrator held on one mic at a
   time; the level of its tone gives that mic's sensitivity in dBFS of 94 dB SPL,
   written out as the rig's ``device.mic_sensitivity``.
"""

import warnings
from dataclasses import dataclass

import numpy as np

from .calibration.measure import CLIP_DBFS
from .control.inputs import DEAD_DB, STUCK_MIN
from .dsp.sweep import deconvolve, exponential_sweep
from .levels import SPL_94, dbfs

SILENCE_S = 2.5  # the inputs' take
SETTLE_S = 0.5  # its first part is left out: the stream's round trip (zeros), filters settling
SWEEP_S = 1.0  # each output's sweep
ANSWER_DB = 20.0  # an input answers an output when its response's peak stands this far above its noise
ONSET = 0.5  # a response's arrival: its first sample at this fraction of its peak
FIRST_S = 0.1e-3  # inputs heard within this of the earliest hear an output first
PLACE_S = 0.15e-3  # a mic whose delays miss its place in the scene by more (median over the loudspeakers) is named
NEAR_M = 0.03  # a mic this much farther than the nearest one is as near (the spacing of real rigs is more)
SHOWN = 3  # inputs listed per output in the table (the JSON has every one that answers)
CALIBRATOR_S = 2.0
CALIBRATOR_HZ = 1000.0


def roles(rig):
    """Device input channel -> its role ('inner', 'outer', 'reference'); unused inputs are left out."""
    ch = rig.channels
    out = {c: "inner" for c in ch.inner}
    out.update({c: "outer" for c in ch.outer})
    if ch.reference is not None:
        out[ch.reference] = "reference"
    return out


def reference_is_mic(rig):
    """True where ``channels.reference`` is a mic (an acoustic reference, or a simulated scene's reference mic),
    not the primary's drive looped back."""
    return rig.control.source == "acoustic" or (rig.scene is not None and rig.scene.reference_mic is not None)


def outputs(rig):
    """The outputs a probe plays, in order: (device output channel, its role), the actuators then the primary."""
    ch = rig.channels
    out = [(c, f"actuator {i + 1}") for i, c in enumerate(ch.actuators)]
    if ch.primary is not None:
        out.append((ch.primary, "primary"))
    return out


def _named(channel, role):
    return f"input {channel} ({role})"


# ------------------------------------------------------------------ 1. inputs
def survey_inputs(rig, recording, rate_hz):
    """Level, floor and state of every device input from a silent take (frames x inputs).

    Returns
    -------
    list of dict
        ``{input, role, rms_dbfs, peak_dbfs, floor_dbfs, rms_db_spl, floor_db_spl, state}``, state one of
        ``ok``, ``dead``, ``stuck``, ``clipping``; role ``unused`` for an input the rig does not read.
    """
    from scipy.signal import butter, sosfiltfilt

    role = roles(rig)
    lo, hi = rig.calibration.band_hz
    sos = butter(4, [lo, min(hi, 0.45 * rate_hz)], btype="bandpass", fs=rate_hz, output="sos")
    x = recording.astype(float)
    band = sosfiltfilt(sos, x, axis=0)
    out = []
    for i in range(x.shape[1]):
        col = x[:, i]
        peak = float(np.max(np.abs(col)))
        entry = {"input": i + 1, "role": role.get(i + 1, "unused"), "rms_dbfs": dbfs(col),
                 "peak_dbfs": 20 * np.log10(peak) if peak > 0 else -np.inf, "floor_dbfs": dbfs(band[:, i])}
        sens = rig.device.sensitivity_dbfs(i + 1)
        entry["rms_db_spl"] = None if sens is None else entry["rms_dbfs"] - sens + SPL_94
        entry["floor_db_spl"] = None if sens is None else entry["floor_dbfs"] - sens + SPL_94
        if np.ptp(col) == 0:
            # a silent drive's loopback reads zero: the reference is judged by the primary's sweep
            loopback = entry["role"] == "reference" and not reference_is_mic(rig)
            entry["state"] = "stuck" if abs(col[0]) > STUCK_MIN else "ok" if loopback else "dead"
        elif peak >= 10 ** (CLIP_DBFS / 20):
            entry["state"] = "clipping"
        else:
            entry["state"] = "ok"
        out.append(entry)
    mics = [e for e in out if e["role"] in ("inner", "outer") and e["state"] == "ok"]
    if len(mics) >= 3:  # far under the others: a preamp's hiss, no mic behind it
        median = float(np.median([e["floor_dbfs"] for e in mics]))
        for e in mics:
            if e["floor_dbfs"] < median - DEAD_DB:
                e["state"] = "dead"
    return out


# ------------------------------------------------------------------ 2. wiring
def _arrival(x, peak):
    """The sample of a response's arrival: the top of its first lobe that reaches ONSET of its `peak` (a pure
    delay's exact value, a loopback's; the direct sound's peak)."""
    k = int(np.flatnonzero(np.abs(x) >= ONSET * peak)[0])
    while k + 1 < len(x) and abs(x[k + 1]) > abs(x[k]) and x[k + 1] * x[k] > 0:
        k += 1
    return k


def arrivals(ir, noise_ir, rate_hz, pre):
    """Per input: (answers, delay in s, polarity +1/-1, level of the response's peak in dB re its noise).

    `ir` and `noise_ir` are (frames x inputs) responses deconvolved from the sweep's take and from the silent
    take; time zero at row `pre` (the responses ring a little before it, band-limited)."""
    causal = ir[: len(ir) // 2]
    peak = np.max(np.abs(causal), axis=0)
    noise = np.sqrt(np.mean(noise_ir[: len(ir) // 2] ** 2, axis=0))
    with np.errstate(divide="ignore", invalid="ignore"):
        snr = 20 * np.log10(peak / noise)
    snr = np.where(peak > 0, np.where(noise > 0, snr, np.inf), -np.inf)
    out = []
    for i in range(ir.shape[1]):
        if not snr[i] >= ANSWER_DB:
            out.append((False, None, None, float(snr[i])))
            continue
        k = _arrival(causal[:, i], peak[i])
        out.append((True, (k - pre) / rate_hz, int(np.sign(causal[k, i])), float(snr[i])))
    return out


@dataclass
class Expected:
    """What the rig says each output should sound like: `first` (output channel -> (the inputs that should
    hear it first, the sentence that says so)) and `delays` (actuators x mics, s, up to one common offset;
    None where not known), from `source` ('scene' or 'calibration FOLDER')."""

    first: dict
    delays: object
    source: str
    what: str  # "in the rig" or "in the calibration"


def expected_first(rig):
    """Per output channel the rig plays: the inputs that should hear it first, from the rig's scene."""
    return expected(rig).first


def expected(rig, calibration=None):
    """The Expected wiring: from a calibration of this rig where one is given (what was measured on it),
    else from the rig's scene (the distances over the speed of sound), else nothing to compare with."""
    ch = rig.channels
    mics = list(ch.inner + ch.outer)
    role = roles(rig)
    first = {}
    if calibration is not None:
        delays = calibration_delays(calibration)
        for a, c in enumerate(ch.actuators):
            d = delays[a]
            if np.all(np.isnan(d)):
                continue
            t0 = np.nanmin(d)
            near = [mics[m] for m in np.flatnonzero(d <= t0 + FIRST_S)]
            first[c] = (near, f"actuator {a + 1} was heard first at input {near[0]} ({role[near[0]]})")
        folder = getattr(calibration, "folder", None)
        return Expected(first, delays, "calibration" + (f" {folder}" if folder else ""), "in the calibration")
    sc = rig.scene
    if sc is None:
        return Expected({}, None, None, "in the rig")
    pos = np.concatenate([sc.inner, sc.outer])
    for a, c in enumerate(ch.actuators):
        d = np.linalg.norm(pos - np.asarray(sc.actuators[a]), axis=1)
        near = [mics[m] for m in np.flatnonzero(d <= d.min() + NEAR_M)]
        nearest = mics[int(np.argmin(d))]
        first[c] = (near, f"actuator {a + 1}'s nearest mic is input {nearest} ({role[nearest]})")
    if ch.primary is not None:
        if ch.reference is not None and not reference_is_mic(rig):
            first[ch.primary] = ([ch.reference], f"the primary's drive is looped back to input {ch.reference} "
                                                 "(reference)")
        elif sc.primary.kind == "point":  # an acoustic reference's mic among the mics
            heard = mics + ([ch.reference] if sc.reference_mic is not None else [])
            where = np.concatenate([pos, np.reshape([] if sc.reference_mic is None else sc.reference_mic, (-1, 3))])
            d = np.linalg.norm(where - np.asarray(sc.primary.position), axis=1)
            nearest = heard[int(np.argmin(d))]
            first[ch.primary] = ([heard[m] for m in np.flatnonzero(d <= d.min() + NEAR_M)],
                                 f"the primary's nearest mic is input {nearest} ({role[nearest]})")
    acoustic = np.linalg.norm(np.asarray(sc.actuators)[:, None] - pos[None], axis=2) / sc.speed_of_sound
    return Expected(first, acoustic, "scene", "in the rig")


def calibration_delays(calibration):
    """Actuators x mics arrival times (s) in a calibration's stage-present FRFs: their impulse responses
    (:func:`~anc_audio.calibration.exchange.impulse_responses`) read as the probe reads its own (NaN where
    a path is more than ANSWER_DB under the actuator's strongest)."""
    from .calibration.exchange import impulse_responses

    st = calibration.stages["present"]
    rate = calibration.rig["device"]["samplerate_hz"]
    A = calibration.H_i.shape[2]
    ir = impulse_responses(st.frequencies, st.frf[:, :, :A], rate)  # N x mics x A
    out = np.full((A, ir.shape[1]), np.nan)
    for a in range(A):
        x = ir[: len(ir) // 2, :, a]
        peak = np.max(np.abs(x), axis=0)
        for m in np.flatnonzero(peak >= peak.max() * 10 ** (-ANSWER_DB / 20)):
            out[a, m] = _arrival(x[:, m], peak[m]) / rate
    return out


def wiring_checks(rig, wiring, calibration=None, exp=None):
    """Mismatches between what was heard (`wiring`, from :func:`probe`) and what the rig says (its calibration,
    else its scene: :func:`expected`): lines.

    An actuator's output whose first input is not one that should hear it first is named, with the actuator
    whose delays to every mic (the calibration's, or the scene's distances over the speed of sound, plus one
    offset: the round trip) its own delays fit best; then, over the outputs that fit their own place, a mic
    whose delays fit another mic's place better than its own. `exp`: that Expected, where the caller has it."""
    lines = []
    exp = expected(rig, calibration) if exp is None else exp
    places = _places(rig, wiring, exp.delays)
    for w in wiring:
        if not w["heard"]:
            lines.append(f"output {w['output']} ({w['role']}): no input answers: is the loudspeaker connected, "
                         "powered and turned up?")
            continue
        if w["output"] not in exp.first or set(w["first"]) & set(exp.first[w["output"]][0]):
            continue
        line = f"output {w['output']} is heard first at input {w['first'][0]}; {exp.what}, {exp.first[w['output']][1]}"
        like = places["outputs"].get(w["output"])
        if like is not None:
            line += f" (it sounds like actuator {like + 1}: are two cables swapped?)"
        lines.append(line)
    lines += places["mics"]
    # an input inverted against the others, at every output it answers
    signs = {}
    for w in wiring:
        for h in w["heard"]:
            if h["role"] in ("inner", "outer"):
                signs.setdefault(h["input"], []).append(h["polarity"])
    if signs:
        majority = np.sign(sum(sum(v) for v in signs.values())) or 1
        for c, v in sorted(signs.items()):
            if len(v) >= 2 and all(x == -majority for x in v):
                lines.append(f"input {c} ({roles(rig)[c]}) answers every output with the opposite polarity of the "
                             "other mics: a miswired cable or an inverting preamp")
    return lines


def _measured_delays(rig, wiring):
    """The probe's delays as actuators x mics, s (NaN: not heard)."""
    ch = rig.channels
    mics = list(ch.inner + ch.outer)
    measured = np.full((len(ch.actuators), len(mics)), np.nan)
    by_output = {w["output"]: w for w in wiring}
    for a, out in enumerate(ch.actuators):
        for h in by_output.get(out, {"heard": []})["heard"]:
            if h["input"] in mics:
                measured[a, mics.index(h["input"])] = h["delay_s"]
    return measured


def _places(rig, wiring, acoustic):
    """Which places the measured delays fit, against the expected delays `acoustic` (actuators x mics; None:
    nothing to compare): {'outputs': {output channel: the actuator (0-based) whose place its delays fit,
    where that is not its own}, 'mics': [lines naming mics that fit another's]}."""
    out = {"outputs": {}, "mics": []}
    if acoustic is None or len(rig.channels.actuators) < 2:
        return out
    measured = _measured_delays(rig, wiring)
    if np.sum(~np.isnan(measured)) < 3:
        return out
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows: outputs nobody heard
        offset = np.nanmedian(measured - acoustic)  # the round trip, and the direct sound's peak behind a wavefront
        resid = measured - offset
        # rows: each output's delays against every actuator's place (median over the mics)
        rows = np.nanmedian(np.abs(resid[:, None, :] - acoustic[None, :, :]), axis=2)
        own = np.diag(rows)
        for a, c in enumerate(rig.channels.actuators):
            best = int(np.nanargmin(rows[a])) if np.any(~np.isnan(rows[a])) else a
            if best != a and rows[a, best] < own[a] / 3:
                out["outputs"][c] = best
        fits = own <= PLACE_S
        if np.sum(fits) < 3:
            return out
        mics = list(rig.channels.inner + rig.channels.outer)
        role = roles(rig)
        cols = np.nanmedian(np.abs(resid[fits][:, :, None] - acoustic[fits][:, None, :]), axis=0)  # mic x place
        for j in range(len(mics)):
            if np.sum(~np.isnan(resid[fits, j])) < 3:
                continue
            miss = cols[j]
            k = int(np.nanargmin(miss))
            if miss[j] > PLACE_S and k != j and miss[k] < miss[j] / 3:
                out["mics"].append(f"input {mics[j]} ({role[mics[j]]}) hears the loudspeakers as the mic of input "
                                   f"{mics[k]} ({role[mics[k]]}) should ({miss[j] * 1e3:.2f} ms off its own place, "
                                   f"{miss[k] * 1e3:.2f} ms off that one): are two mic cables swapped?")
    return out


def round_trip(rig, wiring):
    """(seconds, how it was found) from the probe's wiring: the reference's loopback, else the first
    arrivals less the acoustic paths of the rig's scene; (None, ...) when neither is known."""
    ch = rig.channels
    by_output = {w["output"]: w for w in wiring}
    if ch.primary is not None and ch.reference is not None and ch.primary in by_output and \
            not reference_is_mic(rig):
        for h in by_output[ch.primary]["heard"]:
            if h["input"] == ch.reference:
                return h["delay_s"], "the reference input's loopback of the primary's drive"
    sc = rig.scene
    if sc is not None:
        mics = list(ch.inner + ch.outer)
        pos = np.concatenate([sc.inner, sc.outer])
        c = sc.speed_of_sound
        est = []
        for a, out in enumerate(ch.actuators):
            for h in by_output.get(out, {"heard": []})["heard"][:1]:
                if h["input"] in mics:
                    d = np.linalg.norm(pos[mics.index(h["input"])] - np.asarray(sc.actuators[a]))
                    est.append(h["delay_s"] - d / c)
        if est:
            return float(np.median(est)), "the first arrivals less the scene's distances over the speed of sound"
    return None, "unknown: no reference loopback and no positions (the earliest arrival bounds it)"


# ------------------------------------------------------------------ 3. sensitivity
def tone_level_dbfs(x, frequency_hz, rate_hz):
    """RMS level (dBFS) of the tone at `frequency_hz` in each column of `x` (a lock-in over whole periods)."""
    n = int(len(x) // (rate_hz / frequency_hz) * (rate_hz / frequency_hz))
    t = np.arange(n) / rate_hz
    z = np.exp(-2j * np.pi * frequency_hz * t) @ x[:n].astype(float) * 2 / n
    with np.errstate(divide="ignore"):
        return 20 * np.log10(np.abs(z) / np.sqrt(2))


# ------------------------------------------------------------------ the whole probe
class Probe:
    """Runs the probe's takes on a backend (the simulator's stands in for a lab's hands where one is asked).

    Parameters
    ----------
    rig, backend
    prompt : callable
        ``prompt(message)`` asks the user and waits (``--yes``: goes on).
    progress : callable, optional
        ``progress(done, total, name)`` after each take.
    """

    def __init__(self, rig, backend, prompt, progress=None, calibration=None):
        self.rig, self.backend, self.prompt, self.progress = rig, backend, prompt, progress
        self.calibration = calibration
        self.rate = backend.samplerate_hz
        cal = rig.calibration
        self.f1, self.f2 = cal.band_hz[0] / np.sqrt(2), min(cal.band_hz[1] * np.sqrt(2), 0.45 * self.rate)
        self.sweep = exponential_sweep(self.f1, self.f2, SWEEP_S, self.rate, cal.level_dbfs)
        self.tail = int(round(cal.tail_s * self.rate))
        self.pre = int(round(0.03 * self.rate))
        self.simulator = getattr(backend, "simulator", None)

    def _take(self, signal, name):
        from .backends.stream import clean_take

        return clean_take(self.backend, signal, self.rig.calibration.retakes, name)  # an xrun spoils a response

    def _responses(self, rec):
        ir = deconvolve(rec.astype(float), self.sweep, self.rate, self.f1, self.f2)
        return np.roll(ir, self.pre, axis=0)

    def run(self, calibrator_db=None, calibrator_hz=CALIBRATOR_HZ):
        rig = self.rig
        outs = outputs(rig)
        total = 1 + len(outs) + (len(rig.channels.inner + rig.channels.outer) if calibrator_db else 0)
        n = len(self.sweep) + self.tail
        if self.simulator is not None and self.simulator.primary_internal:
            self.simulator.set_primary("off")
        silence = self._take(np.zeros((max(n, int(SILENCE_S * self.rate)), self.backend.outputs), np.float32),
                             "silence")
        inputs = survey_inputs(rig, silence[int(SETTLE_S * self.rate):], self.rate)
        self._report(1, total, "inputs")
        noise_ir = self._responses(silence[:n])
        self.prompt(f"The probe now plays a {SWEEP_S:g} s sweep at {rig.calibration.level_dbfs:g} dBFS on each of "
                    f"{len(outs)} outputs in turn; press Enter")
        role = roles(rig)
        wiring = []
        for k, (channel, name) in enumerate(outs):
            signal = np.zeros((n, self.backend.outputs), np.float32)
            signal[: len(self.sweep), channel - 1] = self.sweep
            rec = self._take(signal, name)
            ir = self._responses(rec)
            for e, peak in zip(inputs, np.max(np.abs(rec), axis=0)):
                if peak >= 10 ** (CLIP_DBFS / 20) and e["state"] == "ok":
                    e["state"] = "clipping"  # at the sweep's level: calibration would retake it lower
                    e["clipping_with"] = name
            heard = [{"input": i + 1, "role": role.get(i + 1, "unused"), "delay_s": d, "polarity": s,
                      "snr_db": snr} for i, (yes, d, s, snr) in enumerate(arrivals(ir, noise_ir, self.rate, self.pre))
                     if yes]
            heard.sort(key=lambda h: h["delay_s"])
            first = [h["input"] for h in heard if h["delay_s"] <= heard[0]["delay_s"] + FIRST_S] if heard else []
            wiring.append({"output": channel, "role": name, "first": first, "heard": heard})
            self._report(2 + k, total, name)
        answered = {h["input"] for w in wiring for h in w["heard"]}
        judged = ("inner", "outer") + (("reference",) if rig.channels.primary is not None else ())
        for e in inputs:  # a mic that hears no loudspeaker (a reference no primary's drive) is dead
            if e["role"] in judged and e["state"] == "ok" and e["input"] not in answered:
                e["state"] = "dead"
            elif e["state"] == "dead" and e["input"] in answered:  # a silent input that hears: a noiseless one
                e["state"] = "ok"
        trip, how = round_trip(rig, wiring)
        exp = expected(rig, self.calibration)  # (from a calibration: its impulse responses, read once)
        summary = {"rig": rig.name, "samplerate_hz": self.rate, "inputs": inputs, "wiring": wiring,
                   "round_trip_s": trip, "round_trip_from": how,
                   "earliest_arrival_s": min((w["heard"][0]["delay_s"] for w in wiring if w["heard"]), default=None),
                   "mismatches": wiring_checks(rig, wiring, exp=exp), "expected_from": exp.source,
                   "faults": _faults(inputs)}
        if calibrator_db is not None:
            summary["sensitivity"] = self.calibrator(calibrator_db, calibrator_hz, total)
        if self.simulator is not None and self.simulator.primary_internal:
            self.simulator.set_primary("tone")
        return _finite(summary)

    def calibrator(self, spl_db, frequency_hz, total):
        """Each mic in turn with the calibrator on it: {'mic_sensitivity': {channel: dBFS of 94 dB SPL},
        'notes': [...]}: a mic skipped, or another input reading the tone louder, is noted."""
        rig = self.rig
        mics = list(rig.channels.inner + rig.channels.outer)
        role = roles(rig)
        n = int(CALIBRATOR_S * self.rate)
        got, notes = {}, []
        for k, c in enumerate(mics):
            answer = self.prompt(f"Hold the {spl_db:g} dB SPL calibrator on input {c} ({role[c]}), then press Enter")
            if answer is not None and answer.strip().lower() in ("s", "skip"):
                notes.append(f"input {c}: skipped")
                continue
            if self.simulator is not None:
                self.simulator.hold_calibrator(c, spl_db, frequency_hz)
            try:
                rec = self._take(np.zeros((n, self.backend.outputs), np.float32), f"calibrator on input {c}")
            finally:
                if self.simulator is not None:
                    self.simulator.release_calibrator()
            level = tone_level_dbfs(rec, frequency_hz, self.rate)
            loudest = int(np.argmax(level)) + 1
            if np.max(np.abs(rec[:, c - 1])) >= 10 ** (CLIP_DBFS / 20):
                notes.append(f"input {c} clips with the {spl_db:g} dB SPL calibrator: lower its preamp gain (or "
                             f"use a 94 dB SPL one); input {c} not measured")
            elif not np.isfinite(level[c - 1]):
                notes.append(f"input {c} read no level of the calibrator's tone: input {c} not measured")
            elif loudest != c:
                notes.append(f"input {loudest} read the calibrator louder than input {c} "
                             f"({level[loudest - 1]:.1f} against {level[c - 1]:.1f} dBFS): is it held on input "
                             f"{loudest}? input {c} not measured")
            else:
                got[c] = round(float(level[c - 1] - (spl_db - SPL_94)), 2)
            self._report(total - len(mics) + k + 1, total, f"calibrator on input {c}")
        return {"calibrator_db_spl": spl_db, "calibrator_hz": frequency_hz, "mic_sensitivity": got, "notes": notes}

    def _report(self, done, total, name):
        if self.progress:
            self.progress(done, total, name)


def _finite(v):
    """Plain JSON: numbers rounded (dB to 0.01, seconds to 1 us), a level of silence (-inf) or an SNR without
    noise (inf) as None."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_finite(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return round(float(v), 6) if np.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def _faults(inputs):
    return [{"channel": e["input"], "role": e["role"], "kind": e["state"]} for e in inputs
            if e["state"] != "ok" and e["role"] != "unused"]


def probe(rig, backend, prompt=print, progress=None, calibrator_db=None, calibrator_hz=CALIBRATOR_HZ,
          calibration=None):
    """The probe's summary (plain data); see the module's docstring and docs/commands/probe.md for its keys. With a
    `calibration` of the rig, the wiring is compared with what it measured, else with the rig's scene."""
    return Probe(rig, backend, prompt, progress, calibration).run(calibrator_db, calibrator_hz)
