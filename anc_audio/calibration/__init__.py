"""Calibration: measure with and without the body, identify G, H_i and H_p, keep them (docs/design.md section 5).

:func:`calibrate` runs the stages on a backend and writes ``calibrate/NAME/``;
:func:`identify_folder` recomputes the identification from the stored FRFs;
:func:`identify_from` builds a calibration from another tool's measurements
(:mod:`~anc_audio.calibration.exchange`: SOFA, WAV impulse responses);
:func:`~anc_audio.calibration.store.load` reads a calibration back for a rig
and refuses it when the rig no longer matches.
"""

from pathlib import Path

from ..errors import CalibrationError
from ..files import MB, check_destination, describe
import numpy as np

from . import matching, paths, separation, store
from .checks import check_calibration
from .measure import REPEAT, Measurement, stage_names


def calibrate(rig, backend, out, stage=None, lam=None, prompt=None, progress=None, figures=True, say=None,
              temperature_c=None):
    """Measure the rig's stages on `backend`, identify, and write the calibration folder `out`.

    Before any take, `out` is checked: a folder anc-audio did not write (or a file) is refused, the
    leftovers of interrupted writes are removed, and its file system must be writable with room for what
    the calibration will keep. If writing still fails at the end, what was measured is kept in another
    folder that :func:`identify_folder` completes, and the error names it.

    Parameters
    ----------
    rig : Rig
    backend : Backend
    out : path
    stage : {'present', 'removed'}, optional
        Measure only this stage; the other is taken from `out` when it is
        there (then the calibration is completed), else left for later.
    lam : str or float, optional
        Overrides ``calibration.lambda``.
    prompt : callable
        ``prompt(message)``: asks the user (hardware) and waits; default ``input``.
    progress : callable, optional
        ``progress(stage, done, total, take)``.
    say : callable, optional
        ``say(line)``: what was done to the folder besides writing it (leftovers removed); default print.
    temperature_c : float, optional
        The air's temperature now (degC), kept with the calibration so that `run --temperature` can
        re-warp it; default the rig's ``calibration.temperature_c``, else the simulator's air.

    Returns
    -------
    Calibration or None
        None when a stage is still missing.
    """
    key = matching.rig_key(rig)
    out = Path(out)
    say = say or print
    in_situ = rig.calibration.separation == "in_situ"
    wanted = ("present",) if in_situ else stage_names(rig.calibration.stages)
    if stage is not None and stage not in wanted:
        raise CalibrationError(f"--stage {stage!r}: expected one of {', '.join(wanted)}"
                               + (" (calibration.separation: in_situ measures no removed stage)" if in_situ else ""))
    if in_situ:
        separation.refuse_before(rig, backend)
    store.check_out(out)
    have = {}
    if stage is not None and (out / "calibration.yaml").exists():
        meta = store.read_meta(out)
        matching.check_rig(meta["rig"], rig, out / "calibration.yaml")
        if meta.get("measured_with") not in (None, store.measured_with(backend)):
            raise CalibrationError(f"{out}: its other stage was measured through {meta['measured_with']}: measure "
                                   "both stages through the same backend")
        have = store.load_stages(out, [n for n in meta.get("stages", []) if n != stage])
    m = Measurement(rig, backend, prompt or (lambda msg: input(msg + " ")), progress)
    names = wanted if stage is None else (stage,)
    for line in store.clean_leftovers(out):
        say(line)
    need = len(names) * m.planned_bytes() + store.planned_bytes(have) + store.carried_bytes(out)
    check_destination(out, int(1.1 * need) + 16 * MB, "calibration folder", CalibrationError)
    truth = None
    try:
        measured = {n: m.stage(n) for n in names}
        if in_situ:  # the simulator removes the body all the same: the removal's truth, beside (not kept)
            truth = m.stage("removed")
    finally:
        m.restore()
    m.finish()
    stages = {**have, **measured}
    through = store.measured_with(backend)
    cal = None
    if all(n in stages for n in wanted):
        if in_situ:
            cal = _in_situ(rig, key, backend, stages, truth, lam, measured_at(rig, backend, temperature_c),
                           lambda why: f"{why}; {_rescue(out, key, stages, through, completes=False)}")
        else:
            cal = paths.from_stages(key, stages["present"], stages["removed"], lam,
                                    temperature_c=measured_at(rig, backend, temperature_c), again=stages.get(REPEAT))
            cal.separation = separation.summary(rig, None)
        if cal.drift is not None and cal.drift.warning:
            say(f"warning: {cal.drift.warning}")
    if cal is not None:
        try:
            check_calibration(cal, out, "not written")
        except CalibrationError as exc:
            raise CalibrationError(f"{exc}; {_rescue(out, key, stages, through)}") from None
    try:
        written = dict(measured, **({"removed": stages["removed"]} if in_situ and cal is not None else {}))
        for line in store.write(out, key, written, cal, figures=figures, through=through):
            say(line)
    except OSError as exc:
        raise CalibrationError(f"{out}: cannot write the calibration ({describe(exc)}); "
                               f"{_rescue(out, key, stages, through)}") from None
    return cal


def _in_situ(rig, key, backend, stages, truth, lam, temperature_c, rescued):
    """The in-situ calibration of the measured present stage (:mod:`.separation`): the modelled direct field in
    the removed stage's place, refused where the separation does not hold at a tone (`rescued(why)`: the error's
    line with where the measurement is kept); beside it on the simulator, the removal's truth of the same rig."""
    from ..rig import speed_of_sound

    present = stages["present"]
    stages["removed"] = direct = separation.modelled_stage(rig, backend, present)
    n_i, A = len(rig.channels.inner), len(rig.channels.actuators)
    held, ratio = separation.band(present, direct, n_i, A, rig.calibration.model_tolerance,
                                  speed_of_sound(backend.simulator.temperature_c), within=rig.calibration.band_hz)
    try:
        separation.check(rig, held, ratio, present.frequencies)
    except CalibrationError as exc:
        del stages["removed"]  # what was measured is kept; the model is made again from it
        raise CalibrationError(rescued(str(exc))) from None
    cal = paths.from_stages(key, present, direct, lam, temperature_c=temperature_c)
    errors = None
    if truth is not None and np.any(present.frf[:, :, -1] != 0):
        removal = paths.from_stages(key, present, truth, lam, temperature_c=temperature_c)
        errors = separation.truth_errors(cal, removal)
    cal.separation = separation.summary(rig, held, errors)
    cal.notes.append(f"in situ: the body was not removed; the direct field of every source is the source model's, "
                     f"which holds over {held[0]:g}-{held[1]:g} Hz here")
    return cal


def measured_at(rig, backend, temperature_c=None):
    """The air's temperature of a calibration: given, else the rig's ``calibration.temperature_c``, else the
    simulator's (None: not known)."""
    if temperature_c is not None:
        return float(temperature_c)
    if rig.calibration.temperature_c is not None:
        return rig.calibration.temperature_c
    sim = getattr(backend, "simulator", None)
    return None if sim is None else float(sim.temperature_c)


def _rescue(out, key, stages, through, completes=True):
    """Keep measured stages where they can be finished (or, not `completes`, looked at), after `out` could not be
    written or its calibration was refused; says where."""
    import tempfile
    import time

    name = f"{out.name}-rescued-{time.strftime('%Y%m%d-%H%M%S')}"
    places = []
    for base in (out.parent, Path.cwd(), Path(tempfile.gettempdir()), Path.home()):
        if base.is_dir() and all(base.resolve() != p.resolve() for p in places):
            places.append(base)
    for raw in (True, False):
        for base in places:
            target = base / name
            try:
                store.write(target, key, stages, None, through=through, raw=raw)
            except (OSError, CalibrationError):
                continue
            what = "the measurement is kept" if raw else "the FRFs are kept (not the raw recordings)"
            if not completes:
                return f"the measured stage is kept in {target} (its FRFs{' and recordings' if raw else ''})"
            return f"{what} in {target}: anc-audio identify {target} completes it"
    return f"and no other folder could keep the measurement ({', '.join(map(str, places))})"


def identify_folder(folder, lam=None, figures=True, say=None):
    """Identify again from the FRFs stored in `folder` (no measurement) and rewrite it."""
    meta = store.read_meta(folder)
    stages = store.load_stages(folder)
    cal = paths.from_stages(meta["rig"], stages["present"], stages["removed"], lam,
                            temperature_c=meta.get("temperature_c"), again=stages.get(REPEAT))
    cal.separation = store.separation_of(meta)  # an in-situ one's removed stage is its model's, as stored
    try:
        said = store.write(folder, meta["rig"], {}, cal, figures=figures)
    except OSError as exc:
        raise CalibrationError(f"{folder}: cannot write the identified paths ({describe(exc)}): the folder is "
                               "as it was") from None
    for line in said:
        (say or print)(line)
    return cal


def identify_from(path, rig, out, lam=None, figures=True, say=None, replace_measured=False):
    """A calibration of `rig` in `out` from measurements made elsewhere: a SOFA file (GeneralTF-E or
    GeneralFIR-E) or a folder of WAV impulse responses with its map.yaml (see
    :mod:`~anc_audio.calibration.exchange`). Refuses an `out` that anc-audio did not write, and one that
    holds a calibration anc-audio measured unless `replace_measured` (the user named that folder)."""
    from . import exchange

    key = matching.rig_key(rig)
    out = Path(out)
    store.check_out(out)
    if not replace_measured and store.is_measured(out):
        raise CalibrationError(f"{out}: holds a calibration that anc-audio measured: an import replaces it only when "
                               f"--out names it (--out {out}), else give another --out")
    stages = exchange.read_stages(path, rig)
    cal = paths.from_stages(key, stages["present"], stages["removed"], lam,
                            temperature_c=rig.calibration.temperature_c, again=stages.get(REPEAT))
    cal.notes.append(f"imported from {path}: no noise floors unless the file carries them (lambda auto then "
                     "falls back to GCV)")
    try:
        said = store.write(out, key, stages, cal, figures=figures, through={})  # {}: through what, not known
    except OSError as exc:
        raise CalibrationError(f"{out}: cannot write the calibration ({describe(exc)})") from None
    for line in said:
        (say or print)(line)
    return cal
