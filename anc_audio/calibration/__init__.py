"""Calibration: measure with and without the body, identify G, H_i and H_p, keep them (DESIGN.md section 7).

:func:`calibrate` runs the stages on a backend and writes ``calibrate/NAME/``;
:func:`identify_folder` recomputes the identification from the stored FRFs;
:func:`~anc_audio.calibration.store.load` reads a calibration back for a rig
and refuses it when the rig no longer matches.
"""

from pathlib import Path

from ..errors import CalibrationError
from . import store
from .measure import STAGES, Measurement


def calibrate(rig, backend, out, stage=None, lam=None, prompt=None, progress=None, figures=True):
    """Measure the rig's stages on `backend`, identify, and write the calibration folder `out`.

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

    Returns
    -------
    Calibration or None
        None when a stage is still missing.
    """
    key = store.rig_key(rig)
    out = Path(out)
    if stage is not None and stage not in STAGES:
        raise CalibrationError(f"--stage {stage!r}: expected one of {', '.join(STAGES)}")
    have = {}
    if stage is not None and (out / "calibration.yaml").exists():
        meta = store.read_meta(out)
        store.check_rig(meta["rig"], rig, out / "calibration.yaml")
        if meta.get("measured_with") not in (None, store.measured_with(backend)):
            raise CalibrationError(f"{out}: its other stage was measured through {meta['measured_with']}: measure "
                                   "both stages through the same backend")
        have = store.load_stages(out, [n for n in meta.get("stages", []) if n != stage])
    m = Measurement(rig, backend, prompt or (lambda msg: input(msg + " ")), progress)
    try:
        measured = {n: m.stage(n) for n in (STAGES if stage is None else (stage,))}
    finally:
        m.restore()
    stages = {**have, **measured}
    cal = None
    if all(n in stages for n in STAGES):
        cal = store.from_stages(key, stages["present"], stages["removed"], lam)
    store.write(out, key, measured, cal, figures=figures, through=store.measured_with(backend))
    return cal


def identify_folder(folder, lam=None, figures=True):
    """Identify again from the FRFs stored in `folder` (no measurement) and rewrite it."""
    meta = store.read_meta(folder)
    stages = store.load_stages(folder)
    cal = store.from_stages(meta["rig"], stages["present"], stages["removed"], lam)
    store.write(folder, meta["rig"], {}, cal, figures=figures)
    return cal
