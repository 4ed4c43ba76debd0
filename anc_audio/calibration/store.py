"""A calibration: identified from two measured stages, kept in ``calibrate/NAME/``, refused by a rig it does not fit.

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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from ..acoustics.fir import Fir
from ..errors import CalibrationError
from ..files import MB, pid_alive
from ..rig import to_dict
from . import fit
from .measure import STAGES, Stage

VERSION = 1


def rig_key(rig):
    """The parts of a rig a calibration depends on (plain data)."""
    d = to_dict(rig, path=False)
    key = {"name": d["name"], "backend": d["backend"], "device": d["device"], "channels": d["channels"],
           "control": {k: d["control"][k] for k in ("rate_hz", "frequency_hz", "path_taps", "reference")},
           "calibration": {k: v for k, v in d["calibration"].items() if k != "temperature_c"}}
    if d["scene"] is not None:
        key["scene"] = d["scene"]
    return key


def _key_hash(key):
    """SHA-256 of the calibration-relevant part of a rig."""
    import hashlib
    import json

    return hashlib.sha256(json.dumps(_plain(key), sort_keys=True).encode()).hexdigest()


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def check_rig(key, rig, source):
    """Raise CalibrationError naming the first key where `rig` differs from the calibration's `key`."""
    have, want = _flatten(_plain(rig_key(rig))), _flatten(_plain(key))
    for k in sorted(set(have) | set(want)):
        if have.get(k) != want.get(k):
            raise CalibrationError(f"{source}: calibrated with {k} = {_short(want.get(k))}, but rig {rig.name} "
                                   f"has {_short(have.get(k))}: run anc-audio calibrate again")


def _short(v):
    s = str(v)
    return s if len(s) <= 60 else s[:57] + "..."


def _plain(v):
    """YAML-safe plain data (tuples to lists, numpy scalars to Python)."""
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, np.generic):
        return v.item()
    return v


@dataclass
class Calibration:
    """G, H_i, H_p identified from the two stages, with how good they are.

    Attributes
    ----------
    frequencies : ndarray (F,)
    G : ndarray (F, M_o, N_i)
    H_i, H_p, H : ndarray (F, M_o, A), (F, N_i, A), (F, M_o, A); H = G H_p + H_i
    lam, lam_relative, condition : ndarray (F,)
    firs : dict of Fir
        'G', 'H_i', 'H_p' at the control rate.
    """

    rig: dict
    stages: dict
    lam_method: object
    frequencies: np.ndarray
    G: np.ndarray
    H_i: np.ndarray
    H_p: np.ndarray
    H: np.ndarray
    lam: np.ndarray
    lam_relative: np.ndarray
    condition: np.ndarray
    firs: dict
    estimation_error: float
    estimation_error_unregularized: float
    lambda_curve: np.ndarray
    snr_db_min: float
    notes: list = field(default_factory=list)
    temperature_c: float = None  # the air's while the stages were measured (None: not known)

    @property
    def f0_index(self):
        return int(np.argmin(np.abs(self.frequencies - self.rig["control"]["frequency_hz"])))

    @property
    def measurement_seconds(self):
        return float(sum(s.measurement_seconds for s in self.stages.values()))

    @property
    def wall_seconds(self):
        return float(sum(s.wall_seconds for s in self.stages.values()))

    def scattered_primary(self):
        """Measured and estimated scattered field of the primary at the outer mics at f0: (s, G p)."""
        n_i = self.G.shape[2]
        i = self.f0_index
        pres, rem = self.stages["present"].frf[i], self.stages["removed"].frf[i]
        s = pres[n_i:, -1] - rem[n_i:, -1]
        return s, self.G[i] @ pres[:n_i, -1]

    def fir_errors(self, indices=None):
        """||FIR(f) - target(f)|| / ||target(f)|| of G, H_i and H_p at the control rate (Frobenius), at f0
        or the median over the calibration frequencies `indices`."""
        idx = [self.f0_index] if indices is None else indices
        f = self.frequencies[idx]
        d = self.rig["device"]["samplerate_hz"], self.rig["control"]["rate_hz"]
        chain = fit.chain_response(f, *d)[:, None, None]
        out = {}
        for k, ref in (("G", self.G[idx]), ("H_i", self.H_i[idx] * chain), ("H_p", self.H_p[idx] * chain)):
            err = np.linalg.norm(self.firs[k].response(f) - ref, axis=(1, 2)) / np.linalg.norm(ref, axis=(1, 2))
            out[k] = float(np.median(err))
        return out

    def control_band(self):
        """Indices of the calibration frequencies that broadband control fits (None for tonal control)."""
        ctl = self.rig["control"]
        if ctl.get("reference", "tonal") != "broadband":
            return None
        return np.flatnonzero(fit.in_pass_band(self.frequencies, ctl["rate_hz"], self.rig["calibration"]["band_hz"][0]))

    def summary(self):
        """The JSON summary of `anc-audio calibrate` and `identify`."""
        i = self.f0_index
        return {"name": self.rig["name"], "frequency_hz": float(self.frequencies[i]),
                "estimation_error": self.estimation_error,
                "estimation_error_unregularized": self.estimation_error_unregularized,
                "lambda": {"method": self.lam_method, "absolute": float(self.lam[i]),
                           "relative": float(self.lam_relative[i]), "condition_T_in": float(self.condition[i])},
                "snr_db_min": self.snr_db_min,
                "round_trip_s": float(self.stages["present"].round_trip_s),
                "measurement_seconds": round(self.measurement_seconds, 3),
                "wall_seconds": round(self.wall_seconds, 3),
                "fir_error_at_f0": self.fir_errors(),
                **({} if self.control_band() is None else
                   {"fir_error_band_median": self.fir_errors(self.control_band())}),
                "temperature_c": self.temperature_c, "notes": list(self.notes)}


# ---------------------------------------------------------------- files
WRITTEN_BY = "anc-audio"  # calibration.yaml's first key: the folder is a calibration that anc-audio wrote
PARTIAL = ".anc-audio-partial"  # marker file of a folder still being written
OUR_FILES = {"calibration.yaml", "paths.npz", "lambda.png", "scattered.png", PARTIAL} | {
    f"stage-{n}.npz" for n in STAGES}
STAGE_HINT = "anc-audio calibrate --stage {name} measures it again"
PATHS_HINT = "anc-audio identify {folder} rebuilds it from the stages"


def save_stage(stage, raw=True):
    """npz payload of a stage (`raw`: with every take's recording)."""
    rec = {f"recording:{k}": v for k, v in stage.recordings.items()} if raw else {}
    return dict(frequencies=stage.frequencies, frf=stage.frf, noise=stage.noise, levels_dbfs=stage.levels_dbfs,
                round_trip_s=stage.round_trip_s, measurement_seconds=stage.measurement_seconds,
                wall_seconds=stage.wall_seconds, notes=np.array(stage.notes, dtype=str), **rec)


def _open_npz(path, hint):
    """The arrays of an npz file (no pickled objects), or a CalibrationError naming the file and the fix."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise CalibrationError(f"{path}: missing: {hint}") from None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise CalibrationError(f"{path}: damaged ({type(exc).__name__}: {_short(exc)}): {hint}") from None


def _fields(d, path, names, hint):
    missing = [n for n in names if n not in d]
    if missing:
        raise CalibrationError(f"{path}: damaged (no {', '.join(missing)}): {hint}")
    return [d[n] for n in names]


def load_stage(path, name):
    """A :class:`Stage` from its npz file."""
    hint = STAGE_HINT.format(name=name)
    z = _open_npz(path, hint)
    f, frf, noise, levels, rt, ms, ws, notes = _fields(z, path, (
        "frequencies", "frf", "noise", "levels_dbfs", "round_trip_s", "measurement_seconds", "wall_seconds",
        "notes"), hint)
    if frf.ndim != 3 or frf.shape != noise.shape or frf.shape[0] != f.shape[0]:
        raise CalibrationError(f"{path}: damaged (FRFs of shape {frf.shape}, noise {noise.shape}, "
                               f"{f.shape[0]} frequencies): {hint}")
    recs = {k.split(":", 1)[1]: v for k, v in z.items() if k.startswith("recording:")}
    return Stage(name, f, frf, noise, levels, recs, float(rt), float(ms), float(ws), [str(x) for x in notes])


def _write_npz(path, payload, compress=True):
    (np.savez_compressed if compress else np.savez)(path, **payload)


def measured_with(backend):
    """What a calibration was measured through: the round trip of its paths depends on it."""
    return {"backend": type(backend).__name__, "device": str(getattr(backend, "name", ""))}


def is_ours(folder):
    """True when `folder` is a calibration folder that anc-audio wrote (its calibration.yaml says so)."""
    path = Path(folder) / "calibration.yaml"
    try:
        meta = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return False
    # before the marker key, the format's version and the rig's hash told a calibration apart
    return isinstance(meta, dict) and (meta.get("written_by") == WRITTEN_BY or
                                       ("version" in meta and "rig_hash" in meta and "rig" in meta))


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
        if names <= OUR_FILES:  # only files anc-audio writes: nothing of the user's
            found.append((p, kind))
    return found


def clean_leftovers(out):
    """Remove what interrupted writes of calibration `out` left beside it; returns one line per folder.

    A write moves the old calibration aside, then the new one in: killed between the two, the old one is
    the only calibration left, and it is put back instead of removed.
    """
    out = Path(out)
    said = []
    for p, kind in sorted(_leftovers(out), key=lambda x: x[1] != "old"):
        if kind == "old" and not out.exists() and is_ours(p):
            os.replace(p, out)
            said.append(f"{out}: put back the calibration that an interrupted write had moved to {p.name}")
            continue
        size = sum(f.stat().st_size for f in p.iterdir() if f.is_file())
        shutil.rmtree(p, ignore_errors=True)
        said.append(f"{out}: removed {p.name} ({size / (1 << 20):.0f} MB), left by an interrupted write")
    return said


def write(out, rig_key_, stages, calibration=None, figures=True, through=None, raw=True):
    """Write the calibration folder `out` atomically (a temporary folder replaces it).

    `stages` are the stages to (re)write; a stage already in `out` and not
    given is carried over. With `calibration` the identified paths, the YAML
    and the figures are written too. Refuses an `out` that anc-audio did not
    write (:func:`check_out`). New folders get the user's umask.

    Returns
    -------
    list of str
        What was cleaned up first (:func:`clean_leftovers`).
    """
    out = Path(out)
    check_out(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    said = clean_leftovers(out)
    tmp = _leftover_name(out, "tmp")
    os.mkdir(tmp)  # not mkdtemp: that makes it 0700, whatever the user's umask
    try:
        (tmp / PARTIAL).write_text(f"being written by anc-audio, process {os.getpid()}\n")
        for name in STAGES:
            target = tmp / f"stage-{name}.npz"
            if name in stages:
                _write_npz(target, save_stage(stages[name], raw), compress=False)  # recordings hardly compress
            elif (out / target.name).exists():
                shutil.copy2(out / target.name, target)
        meta = {"written_by": WRITTEN_BY, "version": VERSION, "rig_hash": _key_hash(rig_key_),
                "rig": _plain(rig_key_),
                "stages": sorted(n for n in STAGES if (tmp / f"stage-{n}.npz").exists())}
        if through is None and (out / "calibration.yaml").exists():
            through = read_meta(out).get("measured_with")
        meta["measured_with"] = through
        if calibration is not None:
            _write_npz(tmp / "paths.npz", _paths_payload(calibration))
            meta.update(_plain(calibration.summary()))
            meta["lambda"]["method"] = _plain(calibration.lam_method)
            if figures:
                from ..figures import calibration_figures

                calibration_figures(calibration, tmp)
        (tmp / "calibration.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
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
            total += sum(r.nbytes for r in st.recordings.values())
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
        raise CalibrationError(f"{path}: damaged ({type(exc).__name__}: {_short(exc)}): {redo}") from None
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


def load_stages(folder, names=STAGES):
    """The stored stages of a calibration folder."""
    folder = Path(folder)
    out = {}
    for n in names:
        p = folder / f"stage-{n}.npz"
        if not p.is_file():
            raise CalibrationError(f"{folder}: stage {n!r} was not measured: run anc-audio calibrate --stage {n}")
        out[n] = load_stage(p, n)
    return out


def load(folder, rig, backend=None):
    """A stored calibration, refused if `rig` (its channels, rates, scene ...) does not match it, or if
    it was measured through another kind of backend or device than `backend` (another round trip)."""
    meta = read_meta(folder)
    check_rig(meta["rig"], rig, Path(folder) / "calibration.yaml")
    if backend is not None and meta.get("measured_with") not in (None, measured_with(backend)):
        was, now = meta["measured_with"], measured_with(backend)
        raise CalibrationError(f"{Path(folder) / 'calibration.yaml'}: measured through {was['backend']} "
                               f"{was['device']!r}, now run through {now['backend']} {now['device']!r}: the round trip "
                               "differs; calibrate again through this one")
    if "estimation_error" not in meta:
        raise CalibrationError(f"{folder}: only stages {meta.get('stages')} were measured: calibration incomplete")
    stages = load_stages(folder)
    path = Path(folder) / "paths.npz"
    hint = PATHS_HINT.format(folder=folder)
    z = _open_npz(path, hint)
    names = ["frequencies", "G", "H_i", "H_p", "H", "lam", "lam_relative", "condition", "lambda_curve"]
    names += [f"{k}:{f}" for k in ("G", "H_i", "H_p") for f in ("rate_hz", "delay", "taps", "error")]
    _fields(z, path, names, hint)
    firs = {k: Fir(float(z[f"{k}:rate_hz"]), z[f"{k}:delay"], z[f"{k}:taps"], error=z[f"{k}:error"])
            for k in ("G", "H_i", "H_p")}
    return Calibration(rig=meta["rig"], stages=stages, lam_method=meta["lambda"]["method"],
                       frequencies=z["frequencies"], G=z["G"], H_i=z["H_i"], H_p=z["H_p"], H=z["H"],
                       lam=z["lam"], lam_relative=z["lam_relative"], condition=z["condition"], firs=firs,
                       estimation_error=meta["estimation_error"],
                       estimation_error_unregularized=meta["estimation_error_unregularized"],
                       lambda_curve=z["lambda_curve"], snr_db_min=meta["snr_db_min"],
                       notes=meta.get("notes", []), temperature_c=meta.get("temperature_c"))
