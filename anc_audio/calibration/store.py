"""A calibration's files, in ``calibrate/NAME/``: written whole or not at all, read back only for a rig that
matches it (:mod:`~anc_audio.calibration.matching`), a stage's raw recordings read from disk only when asked for.

Folder layout (every write goes to a temporary folder that then replaces the
old one, so an interrupted write loses nothing)::

    calibration.yaml      what was measured and found: rig, rates, lambda, SNR, errors, durations
    stage-present.npz     raw recordings, FRFs, noise floors and levels of the stage with the body
    stage-removed.npz     the same without the body
    paths.npz             G(f), H(f), lambda(f), and the FIRs G, H_i, H_p at the control rate
    lambda.png            estimation error against lambda at f0
    scattered.png         measured and estimated scattered field at the outer mics at f0 (the paper's Figs 10, 11)
"""

import os
import re
import secrets
import shutil
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import yaml

from ..dsp.fir import Fir
from ..errors import CalibrationError
from .checks import check_calibration, check_paths, check_stage
from ..files import MB, pid_alive, plain, short
from ..signals import Held
from .matching import check_rig, key_hash
from .measure import REPEAT, STAGES, Stage, stage_names
from .result import Calibration

VERSION = 1
ALL_STAGES = STAGES + (REPEAT,)  # A-B-A's repeat is stored beside the two


# ---------------------------------------------------------------- files
WRITTEN_BY = "anc-audio"  # calibration.yaml's first key: the folder is a calibration that anc-audio wrote
PARTIAL = ".anc-audio-partial"  # marker file of a folder still being written
OUR_FILES = {"calibration.yaml", "paths.npz", "lambda.png", "scattered.png", PARTIAL} | {
    f"stage-{n}.npz" for n in ALL_STAGES}
STAGE_HINT = "anc-audio calibrate --stage {name} measures it again"
PATHS_HINT = "anc-audio identify {folder} rebuilds it from the stages"


def save_stage(stage, raw=True):
    """npz payload of a stage (`raw`: with every take's recording)."""
    rec = {f"{RECORDING}{k}": v for k, v in stage.recordings.items()} if raw else {}
    if stage.reference_frf is not None:  # an acoustic reference's mic
        rec.update(reference_frf=stage.reference_frf, reference_noise=stage.reference_noise)
    return dict(frequencies=stage.frequencies, frf=stage.frf, noise=stage.noise, levels_dbfs=stage.levels_dbfs,
                round_trip_s=stage.round_trip_s, measurement_seconds=stage.measurement_seconds,
                wall_seconds=stage.wall_seconds, notes=np.array(stage.notes, dtype=str), **rec)


def _open_npz(path, hint, names):
    """The arrays `names` of an npz file (no pickled objects; no other array is read) and the names of all it
    holds, or a CalibrationError naming the file and the fix."""
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [n for n in names if n not in z.files]
            if missing:
                raise CalibrationError(f"{path}: damaged (no {', '.join(missing)}): {hint}")
            return [z[n] for n in names], list(z.files)
    except FileNotFoundError:
        raise CalibrationError(f"{path}: missing: {hint}") from None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise CalibrationError(f"{path}: damaged ({type(exc).__name__}: {short(exc)}): {hint}") from None


class StoredRecordings(Mapping):
    """A stored stage's raw recordings by take, each read from its npz file when it is asked for (a run needs
    none of them: about 290 MB per stage of paper-config3 with ``keep_raw``)."""

    def __init__(self, path, names, hint):
        self.path, self._names, self._hint = Path(path), list(names), hint

    def __getitem__(self, take):
        if take not in self._names:
            raise KeyError(take)
        return _open_npz(self.path, self._hint, [f"{RECORDING}{take}"])[0][0]

    def __iter__(self):
        return iter(self._names)

    def __len__(self):
        return len(self._names)

    @property
    def nbytes(self):
        """The recordings' size, from the file's table of contents (nothing read)."""
        with zipfile.ZipFile(self.path) as z:
            return sum(i.file_size for i in z.infolist() if i.filename.startswith(RECORDING))


RECORDING = "recording:"  # the npz names of a stage's raw recordings: recording:<take>


def load_stage(path, name, key):
    """A :class:`Stage` from its npz file (its recordings: :class:`StoredRecordings`), its numbers checked
    (:func:`~anc_audio.calibration.checks.check_stage`; `key` names the rig's mics and sources)."""
    hint = STAGE_HINT.format(name=name)
    (f, frf, noise, levels, rt, ms, ws, notes), files = _open_npz(path, hint, (
        "frequencies", "frf", "noise", "levels_dbfs", "round_trip_s", "measurement_seconds", "wall_seconds",
        "notes"))
    if frf.ndim != 3 or frf.shape != noise.shape or frf.shape[0] != f.shape[0]:
        raise CalibrationError(f"{path}: damaged (FRFs of shape {frf.shape}, noise {noise.shape}, "
                               f"{f.shape[0]} frequencies): {hint}")
    recs = StoredRecordings(path, [k[len(RECORDING):] for k in files if k.startswith(RECORDING)], hint)
    ref = [None, None]
    if "reference_frf" in files:  # an acoustic reference's mic
        ref = _open_npz(path, hint, ("reference_frf", "reference_noise"))[0]
        if ref[0].shape != frf.shape[::2] or ref[1].shape != ref[0].shape:
            raise CalibrationError(f"{path}: damaged (the reference mic's FRFs of shape {ref[0].shape}, noise "
                                   f"{ref[1].shape}, for {frf.shape[0]} frequencies and {frf.shape[2]} sources): "
                                   f"{hint}")
    stage = Stage(name, f, frf, noise, levels, recs, float(rt), float(ms), float(ws), [str(x) for x in notes],
                  reference_frf=ref[0], reference_noise=ref[1])
    return check_stage(stage, key, path, hint)


def _write_npz(path, payload, compress=True):
    (np.savez_compressed if compress else np.savez)(path, **payload)


def measured_with(backend):
    """What a calibration was measured through: the round trip of its paths depends on it."""
    return {"backend": type(backend).__name__, "device": str(getattr(backend, "name", ""))}


def _own_meta(folder):
    """The calibration.yaml of `folder` when anc-audio wrote it (see :func:`is_ours`), else None."""
    path = Path(folder) / "calibration.yaml"
    try:
        meta = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return None
    # before the marker key, the format's version and the rig's hash told a calibration apart
    ours = isinstance(meta, dict) and (meta.get("written_by") == WRITTEN_BY or
                                       ("version" in meta and "rig_hash" in meta and "rig" in meta))
    return meta if ours else None


def is_ours(folder):
    """True when `folder` is a calibration folder that anc-audio wrote (its calibration.yaml says so)."""
    return _own_meta(folder) is not None


def is_measured(folder):
    """True when `folder` holds a calibration that anc-audio measured (not one imported from another tool's
    files, which says it was measured through nothing known: ``measured_with: {}``)."""
    meta = _own_meta(folder)
    return meta is not None and meta.get("measured_with") != {}


def check_out(out):
    """Refuse a destination that anc-audio may not replace: a file, or a folder it did not write.

    An empty folder is taken (nothing of the user's is lost).
    """
    out = Path(out)
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise CalibrationError(f"{out}: not a calibration folder (a {'link' if out.is_symlink() else 'file'}): "
                               "give another --out")
    if out.is_dir() and any(out.iterdir()) and not is_ours(out):
        raise CalibrationError(f"{out}: a folder that anc-audio did not write (no calibration.yaml of its own): "
                               "nothing in it is replaced; give an empty or new folder, or a calibration's")


def _leftover_name(out, kind):
    return out.with_name(f".{out.name}.{kind}-{os.getpid()}-{secrets.token_hex(3)}")


def _leftovers(out):
    """Folders beside `out` that interrupted writes of it left: (path, kind 'tmp' or 'old')."""
    found = []
    prefix = f".{out.name}."
    try:
        entries = list(out.parent.iterdir())
    except OSError:
        return found
    for p in entries:
        rest = p.name[len(prefix):]
        if not p.name.startswith(prefix) or not p.is_dir() or p.is_symlink():
            continue
        m = re.fullmatch(r"(tmp|old)-(\d+)-[0-9a-f]+", rest) or re.fullmatch(r"(old)(\d+)", rest)
        if m:
            kind, pid = m.group(1), int(m.group(2))
            if pid_alive(pid) and pid != os.getpid():
                continue  # another anc-audio is writing this calibration now
        elif re.fullmatch(r"[a-z0-9_]{8}", rest):
            kind = "tmp"  # tempfile.mkdtemp's names, from versions before the pid was in the name
        else:
            continue
        try:
            names = {x.name for x in p.iterdir()}
        except OSError:
            continue
        # only files anc-audio writes, or a write of ours (its marker, its YAML) that carried the user's files
        # along: copies, whose originals stay in the calibration folder (or in this folder, when it is put back)
        if names <= OUR_FILES or PARTIAL in names or is_ours(p):
            found.append((p, kind, names <= OUR_FILES))
    return found


def clean_leftovers(out):
    """Remove what interrupted writes of calibration `out` left beside it; returns one line per folder.

    A write moves the old calibration aside, then the new one in: killed between the two, the old one is
    the only calibration left, and it is put back instead of removed. A leftover that holds files of the
    user's (carried along by the write) is removed only once `out` exists, which holds them too.
    """
    out = Path(out)
    said = []
    for p, kind, only_ours in sorted(_leftovers(out), key=lambda x: x[1] != "old"):
        if kind == "old" and not out.exists() and is_ours(p):
            os.replace(p, out)
            said.append(f"{out}: put back the calibration that an interrupted write had moved to {p.name}")
            continue
        if not only_ours and not out.is_dir():
            continue  # the only place the user's files are left: kept
        size = sum(f.stat().st_size for f in p.rglob("*") if f.is_file() and not f.is_symlink())
        shutil.rmtree(p, ignore_errors=True)
        said.append(f"{out}: removed {p.name} ({size / (1 << 20):.0f} MB), left by an interrupted write")
    return said


def theirs(out):
    """The names in calibration folder `out` that anc-audio did not write (the user's notes, photos ...):
    every write carries them into the new folder."""
    out = Path(out)
    if not out.is_dir() or out.is_symlink():
        return []
    return sorted(p.name for p in out.iterdir() if p.name not in OUR_FILES)


def carried_bytes(out):
    """The size of what a write of `out` carries along (:func:`theirs`)."""
    out = Path(out)
    total = 0
    for name in theirs(out):
        p = out / name
        files = [p] if not p.is_dir() or p.is_symlink() else p.rglob("*")
        total += sum(f.lstat().st_size for f in files if f.is_file() or f.is_symlink())
    return total


def _carry(out, tmp):
    """Copy the user's files and folders of `out` into the new folder `tmp` (links as links)."""
    for name in theirs(out):
        src = out / name
        if src.is_dir() and not src.is_symlink():
            shutil.copytree(src, tmp / name, symlinks=True)
        else:
            shutil.copy2(src, tmp / name, follow_symlinks=False)


def write(out, key, stages, calibration=None, figures=True, through=None, raw=True):
    """Write the calibration folder `out` atomically (a temporary folder replaces it).

    `stages` are the stages to (re)write; a stage already in `out` and not
    given is carried over. With `calibration` the identified paths, the YAML
    and the figures are written too. Refuses an `out` that anc-audio did not
    write (:func:`check_out`); the files of the user's in `out` are carried
    into the new folder (:func:`theirs`). New folders get the user's umask.
    SIGINT and SIGTERM wait until the folder is written, or its temporary
    folder removed after a failure (:class:`~anc_audio.signals.Held`).

    Returns
    -------
    list of str
        What was cleaned up first (:func:`clean_leftovers`).
    """
    out = Path(out)
    check_out(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with Held(start=True):
        return _write(out, key, stages, calibration, figures, through, raw)


def _write(out, key, stages, calibration, figures, through, raw):
    said = clean_leftovers(out)
    tmp = _leftover_name(out, "tmp")
    os.mkdir(tmp)  # not mkdtemp: that makes it 0700, whatever the user's umask
    try:
        (tmp / PARTIAL).write_text(f"being written by anc-audio, process {os.getpid()}\n")
        for name in ALL_STAGES:
            target = tmp / f"stage-{name}.npz"
            if name in stages:
                _write_npz(target, save_stage(stages[name], raw), compress=False)  # recordings hardly compress
            elif (out / target.name).exists():
                shutil.copy2(out / target.name, target)
        meta = {"written_by": WRITTEN_BY, "version": VERSION, "rig_hash": key_hash(key),
                "rig": plain(key),
                "stages": sorted(n for n in ALL_STAGES if (tmp / f"stage-{n}.npz").exists())}
        if through is None and (out / "calibration.yaml").exists():
            through = read_meta(out).get("measured_with")
        meta["measured_with"] = through
        if calibration is not None:
            check_calibration(calibration, out, "not written")
            _write_npz(tmp / "paths.npz", _paths_payload(calibration))
            meta.update(plain(calibration.summary()))
            meta["lambda"]["method"] = plain(calibration.lam_method)
            if figures:
                from ..figures import calibration_figures

                calibration_figures(calibration, tmp)
        (tmp / "calibration.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
        _carry(out, tmp)
        (tmp / PARTIAL).unlink()
        old = None
        if out.exists():
            old = _leftover_name(out, "old")
            os.replace(out, old)
        os.replace(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return said


def planned_bytes(stages, calibration=True, raw=True):
    """About how many bytes :func:`write` puts on disk for these stages (and the paths and figures)."""
    total = 4 * MB if calibration else MB
    for st in stages.values():
        total += st.frf.nbytes + st.noise.nbytes
        if raw:
            r = st.recordings
            total += r.nbytes if isinstance(r, StoredRecordings) else sum(v.nbytes for v in r.values())
    return total


def _paths_payload(cal):
    d = dict(frequencies=cal.frequencies, G=cal.G, H_i=cal.H_i, H_p=cal.H_p, H=cal.H, lam=cal.lam,
             lam_relative=cal.lam_relative, condition=cal.condition, lambda_curve=cal.lambda_curve)
    for k, fir_ in cal.firs.items():
        d[f"{k}:delay"], d[f"{k}:taps"], d[f"{k}:error"] = fir_.delay, fir_.taps, fir_.error
        d[f"{k}:rate_hz"] = fir_.rate_hz
    return d


META_KEYS = ("version", "rig_hash", "rig", "stages")
COMPLETE_KEYS = ("estimation_error", "estimation_error_unregularized", "snr_db_min", "lambda")
RIG_KEYS = ("name", "backend", "device", "channels", "control", "calibration")


def read_meta(folder):
    """The calibration's YAML (and the folder), or a CalibrationError saying what is missing."""
    folder = Path(folder)
    path = folder / "calibration.yaml"
    if not path.is_file():
        raise CalibrationError(f"{folder}: no calibration here (no calibration.yaml): run anc-audio calibrate")
    redo = f"run anc-audio calibrate again (or anc-audio identify {folder}, if its stages are whole)"
    try:
        meta = yaml.safe_load(path.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise CalibrationError(f"{path}: damaged ({type(exc).__name__}: {short(exc)}): {redo}") from None
    if not isinstance(meta, dict) or meta.get("version") != VERSION:
        raise CalibrationError(f"{path}: calibration format {meta.get('version') if isinstance(meta, dict) else '?'}"
                               f", this anc-audio reads {VERSION}: run anc-audio calibrate again")
    missing = [k for k in META_KEYS if k not in meta]
    rig = meta.get("rig")
    if not missing and isinstance(rig, dict):
        missing = [f"rig.{k}" for k in RIG_KEYS if k not in rig]
    elif not missing:
        missing = ["rig"]
    if not missing and "estimation_error" in meta:
        missing = [k for k in COMPLETE_KEYS if k not in meta]
    if missing:
        raise CalibrationError(f"{path}: damaged (no {', '.join(missing)}): {redo}")
    t = meta.get("temperature_c")
    if t is not None and (isinstance(t, bool) or not isinstance(t, (int, float)) or not -50 <= t <= 60):
        raise CalibrationError(f"{path}: temperature_c: {t!r} is not an air temperature in degC (-50 to 60): correct "
                               "it, or set it to null")
    return meta


def load_stages(folder, names=None):
    """The stored stages of a calibration folder, checked (default: present, removed, and A-B-A's repeat where
    the rig measures it)."""
    folder = Path(folder)
    key = read_meta(folder)["rig"]
    if names is None:
        names = stage_names(key["calibration"].get("stages", STAGES))
    out = {}
    for n in names:
        p = folder / f"stage-{n}.npz"
        if not p.is_file():
            raise CalibrationError(f"{folder}: stage {n!r} was not measured: run anc-audio calibrate --stage {n}")
        out[n] = load_stage(p, n, key)
    return out


def load(folder, rig, backend=None):
    """A stored calibration, refused if `rig` (its channels, rates, scene ...) does not match it, or if
    it was measured through another kind of backend or device than `backend` (given: see
    :func:`check_backend`). The stages' raw recordings stay on disk until asked for."""
    meta = read_meta(folder)
    check_rig(meta["rig"], rig, Path(folder) / "calibration.yaml")
    if "estimation_error" not in meta:
        raise CalibrationError(f"{folder}: only stages {meta.get('stages')} were measured: calibration incomplete")
    stages = load_stages(folder)
    path = Path(folder) / "paths.npz"
    names = ["frequencies", "G", "H_i", "H_p", "H", "lam", "lam_relative", "condition", "lambda_curve"]
    names += [f"{k}:{f}" for k in ("G", "H_i", "H_p") for f in ("rate_hz", "delay", "taps", "error")]
    arrays, files = _open_npz(path, PATHS_HINT.format(folder=folder), names)
    z = dict(zip(names, arrays))
    kinds = ["G", "H_i", "H_p"]
    if "F:taps" in files:  # an acoustic reference's feedback paths
        extra = [f"F:{f}" for f in ("rate_hz", "delay", "taps", "error")]
        z.update(zip(extra, _open_npz(path, PATHS_HINT.format(folder=folder), extra)[0]))
        kinds.append("F")
    check_paths({k: v for k, v in z.items() if k in ("G", "H_i", "H_p", "H") or k.endswith(":taps")}, path,
                PATHS_HINT.format(folder=folder))
    firs = {k: Fir(float(z[f"{k}:rate_hz"]), z[f"{k}:delay"], z[f"{k}:taps"], error=z[f"{k}:error"])
            for k in kinds}
    from .drift import formed

    stages, measured, drift = formed(meta["rig"], stages, meta.get("temperature_c"))
    cal = Calibration(rig=meta["rig"], stages=stages, lam_method=meta["lambda"]["method"],
                      frequencies=z["frequencies"], G=z["G"], H_i=z["H_i"], H_p=z["H_p"], H=z["H"],
                      lam=z["lam"], lam_relative=z["lam_relative"], condition=z["condition"], firs=firs,
                      estimation_error=meta["estimation_error"],
                      estimation_error_unregularized=meta["estimation_error_unregularized"],
                      lambda_curve=z["lambda_curve"], snr_db_min=meta["snr_db_min"],
                      notes=meta.get("notes", []), temperature_c=meta.get("temperature_c"),
                      measured_with=meta.get("measured_with"), folder=Path(folder), measured=measured, drift=drift,
                      separation=separation_of(meta))
    if backend is not None:
        check_backend(cal, backend)
    return cal


def separation_of(meta):
    """A stored calibration's separation (Calibration.separation) from its YAML: None where it does not say (one
    written before in-situ separation: a removal)."""
    sep = meta.get("separation")
    if not isinstance(sep, dict):
        return None
    return {**sep, **{k: meta[k] for k in ("estimation_error_in_situ", "estimation_error_removal") if k in meta}}


def check_backend(calibration, backend):
    """Refuse a stored calibration measured through another kind of backend or device than `backend`: the
    round trip of its paths would differ."""
    was, now = calibration.measured_with, measured_with(backend)
    if was and was != now:  # None or {}: not known (an import of another tool's measurements)
        raise CalibrationError(f"{calibration.folder / 'calibration.yaml'}: measured through {was['backend']} "
                               f"{was['device']!r}, now run through {now['backend']} {now['device']!r}: the round trip "
                               "differs; calibrate again through this one")
