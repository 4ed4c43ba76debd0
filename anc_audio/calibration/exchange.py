"""A calibration's measurements out to other tools, and measurements of other tools in (docs/design.md 5).

Out (``anc-audio export``): the FRFs of both stages as SOFA (AES69) GeneralTF-E:
measurements M = (body present, body removed), receivers R = the mics (inner,
then outer, in the rig's order; then an acoustic reference's mic), emitters E = the loudspeakers (actuators, then
the primary), N = the calibration frequencies; the noise floors ride along as
the custom variable ``NoiseFloor`` (MRNE), so that ``lambda: auto`` chooses the
same lambda again. The impulse responses as GeneralFIR-E and as WAV files (one
multichannel file per stage and source, a column per mic, with ``map.yaml``):
the impulse response of :func:`impulse_responses`, whose DFT is the FRFs on the
calibration grid and zero outside the calibration band (band-limited: it rings
at the band's edges; what a calibration measured, nothing invented).

In (``anc-audio identify --from``): a GeneralTF-E or GeneralFIR-E file, or a
folder of WAV impulse responses with its ``map.yaml``, checked against the
rig's mics, sources and band, become the two stages of a calibration, and the
identification runs on them as on a measurement of anc-audio's own.
"""

import os
import warnings
from pathlib import Path

import numpy as np
import yaml

from ..errors import AncError, CalibrationError
from ..files import MB, check_destination, describe, plain
from .checks import MAX_GAIN, check_stage, labels
from .measure import STAGES, Stage, frequency_grid, sources, stage_names

MAP = "map.yaml"
WRITTEN_BY = "anc-audio"


def _sofar():
    try:
        import sofar
    except ImportError:
        raise AncError("SOFA files need sofar, the extra 'exchange': pip install 'anc-audio[exchange]'") from None
    return sofar


def _soundfile():
    try:
        import soundfile
    except (ImportError, OSError):
        raise AncError("WAV files need soundfile (and libsndfile), the extra 'exchange': pip install "
                       "'anc-audio[exchange]'") from None
    return soundfile


# ------------------------------------------------------------------ the transforms
def impulse_responses(frequencies, frf, rate_hz):
    """The impulse responses (N x ...) whose DFT bins are `frf` (F x ...) on the calibration grid.

    N = rate / (the grid's step), rounded; each bin inside the grid's span takes the FRF linearly interpolated
    there (exact where the grid's frequencies are bins: a step that divides the rate), every other bin zero.
    """
    f = np.asarray(frequencies, float)
    step = float(np.median(np.diff(f))) if f.size > 1 else float(f[0])
    n = int(round(rate_hz / step))
    bins = np.arange(n // 2 + 1) * rate_hz / n
    inside = (bins >= f[0] - 1e-9) & (bins <= f[-1] + 1e-9)
    flat = frf.reshape(len(f), -1)
    spec = np.zeros((len(bins), flat.shape[1]), complex)
    for j in range(flat.shape[1]):
        spec[inside, j] = np.interp(bins[inside], f, flat[:, j].real) + 1j * np.interp(bins[inside], f, flat[:, j].imag)
    return np.fft.irfft(spec, n, axis=0).reshape((n,) + frf.shape[1:])


def frequency_responses(ir, rate_hz, frequencies):
    """FRFs (F x ...) at `frequencies` of impulse responses (N x ...), time zero at their first sample
    (H(f) = sum_n h[n] exp(-j 2 pi f n / fs), the project's convention)."""
    n = np.arange(ir.shape[0])
    E = np.exp(-2j * np.pi * np.outer(np.asarray(frequencies, float), n) / rate_hz)
    return (E @ ir.reshape(ir.shape[0], -1)).reshape((len(frequencies),) + ir.shape[1:])


# ------------------------------------------------------------------ names and places
def _acoustic(key):
    """True where the rig key's reference is an acoustic reference's mic: one more receiver."""
    return key["control"].get("source") == "acoustic"


def _receivers(key):
    """The device inputs of the receivers: the mics, then an acoustic reference's mic."""
    ch = key["channels"]
    return list(ch["inner"]) + list(ch["outer"]) + ([ch["reference"]] if _acoustic(key) else [])


def _split(st, acoustic):
    """The stage `st` read with every receiver as a mic, its last receiver (an acoustic reference's mic) set
    apart as the reference's FRFs."""
    if acoustic:
        st.set_reference_apart()
    return st


def _labels(key):
    """(receiver labels, emitter labels) of a rig key: 'input 3 (inner)', 'actuator 2 (output 2)', ..."""
    return labels(key, _acoustic(key))


def _positions(key):
    """(receiver, emitter) positions in m from the rig's scene; zeros where it has none (a plane wave's
    primary: the unit vector towards where it comes from)."""
    ch = key["channels"]
    R, E = len(_receivers(key)), len(ch["actuators"]) + 1
    sc = key.get("scene")
    if not sc:
        return np.zeros((R, 3)), np.zeros((E, 3))
    rec = np.asarray(sc["inner"] + sc["outer"] + ([sc["reference_mic"]] if _acoustic(key) else []), float)
    pr = sc["primary"]
    prim = pr["position"] if pr.get("kind") == "point" else pr.get("direction") or [0.0, 0.0, 0.0]
    return rec, np.vstack([np.asarray(sc["actuators"], float), np.asarray(prim, float)[None]])


# ------------------------------------------------------------------ out
def export(folder, sofa=None, wav=None):
    """Write the calibration in `folder` as SOFA (`sofa`: FILE.sofa, GeneralTF-E, and FILE-ir.sofa,
    GeneralFIR-E) and/or WAV impulse responses (`wav`: a folder). Every target is checked before anything
    is written. Returns the paths written."""
    from . import store

    meta = store.read_meta(folder)
    stages = store.load_stages(folder)  # present, removed, and A-B-A's repeat where the rig measures it
    names = list(stages)
    key = meta["rig"]
    rate = key["device"]["samplerate_hz"]
    if sofa is not None:
        sofa = Path(sofa)
        ir_path = sofa.with_name(sofa.stem + "-ir" + (sofa.suffix or ".sofa"))
        _check_file(sofa, "--sofa")
        _check_file(ir_path, "--sofa", named=False)
    if wav is not None:
        wav = Path(wav)
        _check_wav_folder(wav)
    sofas = []
    if sofa is not None:
        tf = _sofa_object(key, meta, "GeneralTF-E")
        tf.N = stages["present"].frequencies
        frf = np.stack([stages[s].with_reference().transpose(1, 0, 2) for s in names])  # M R N E
        tf.Data_Real, tf.Data_Imag = frf.real, frf.imag
        noise = np.stack([stages[s].with_reference("noise").transpose(1, 0, 2) for s in names])
        tf.add_variable("NoiseFloor", np.nan_to_num(noise, nan=-1.0), "double", "MRNE")
        fir = _sofa_object(key, meta, "GeneralFIR-E")
        ir = np.stack([impulse_responses(stages[s].frequencies, stages[s].with_reference(), rate).transpose(1, 0, 2)
                       for s in names])  # M R N E
        fir.Data_IR = ir
        fir.Data_SamplingRate = float(rate)
        fir.Data_Delay = np.zeros((1, len(ir[0]), ir.shape[3]))
        sofas = [(tf, sofa), (fir, ir_path)]
        check_destination(sofa, frf.nbytes + noise.nbytes + ir.nbytes + MB, "--sofa files", AncError, file=True)
    if wav is not None:
        st = stages["present"]
        frames = int(round(rate / float(np.median(np.diff(st.frequencies)))))
        check_destination(wav, 2 * st.frf.shape[2] * frames * st.with_reference().shape[1] * 4 + MB, "--wav folder",
                          AncError)
    written, tmps = [], []
    try:
        for obj, path in sofas:  # each to a temporary file first: both files or neither
            tmps.append(_sofa_tmp(path))
            _write_sofa(obj, tmps[-1], path)
        wav_tmp = _wav_files(key, stages, wav, rate) if wav is not None else None
        for tmp, (_, path) in zip(tmps, sofas):
            os.replace(tmp, path)
            written.append(path)
        if wav_tmp is not None:
            written.append(_replace_folder(wav_tmp, wav))
    finally:
        for tmp in tmps:
            _unlink(tmp)
    return written


def _unlink(path):
    try:
        path.unlink(missing_ok=True)
    except OSError:  # a folder where nothing could be written has nothing to remove either
        pass


def _sofa_object(key, meta, convention):
    sofar = _sofar()
    s = sofar.Sofa(convention)
    receivers, emitters = _labels(key)
    rec, emi = _positions(key)
    s.ReceiverPosition, s.EmitterPosition = rec, emi
    s.SourcePosition, s.SourcePosition_Type, s.SourcePosition_Units = [0.0, 0.0, 0.0], "cartesian", "metre"
    s.GLOBAL_Title = f"anc-audio calibration of {key['name']}"
    what = {"present": "body present", "removed": "body removed", "present_again": "body present again"}
    s.GLOBAL_Comment = ("measurements: " + ", ".join(what[n] for n in _names(key)) + "; receivers: "
                        + ", ".join(receivers)
                        + "; emitters: " + ", ".join(emitters) + "; recorded full scale per full scale of drive")
    s.GLOBAL_ApplicationName = "anc-audio"
    s.add_attribute("GLOBAL_ANCAudioMeasurements", ", ".join(_names(key)))
    s.add_attribute("GLOBAL_ANCAudioRig", key["name"])
    s.add_attribute("GLOBAL_ANCAudioRigHash", meta["rig_hash"])
    return s


def _check_file(path, option, named=True):
    """A file to write: not a folder, in a folder that exists; one the user did not name (FILE-ir.sofa) is
    replaced only where anc-audio wrote it."""
    if path.is_dir():
        raise AncError(f"{option} {path}: is a folder, not a file to write")
    if not path.parent.is_dir():
        raise AncError(f"{option} {path}: no such folder {path.parent}")
    if not named and path.exists() and not _ours_sofa(path):
        raise AncError(f"{option}: {path} exists and is not a SOFA file of anc-audio's: give another name")


def _ours_sofa(path):
    """True when `path` is a SOFA file that anc-audio wrote (its GLOBAL_ApplicationName)."""
    try:
        import netCDF4

        with netCDF4.Dataset(str(path)) as d:
            return getattr(d, "ApplicationName", None) == "anc-audio"
    except Exception:  # noqa: BLE001 - not netCDF at all, damaged, unreadable: not ours
        return False


def _check_wav_folder(out):
    """A WAV folder to write: new, empty, or an export of anc-audio's holding nothing else (the user's own
    files beside an export are never deleted)."""
    if out.exists() and not out.is_dir():
        raise AncError(f"--wav {out}: is a file, not a folder")
    if not out.exists():
        if not out.parent.is_dir():
            raise AncError(f"--wav {out}: no such folder {out.parent}")
        return
    if not any(out.iterdir()):
        return
    if not _is_ours(out):
        raise AncError(f"{out}: exists and is not a WAV export of anc-audio (no {MAP} of ours): give a new or empty "
                       "folder")
    mapping = yaml.safe_load((out / MAP).read_text())
    ours = {MAP} | {str(f) for st in mapping.get("stages", {}).values() if isinstance(st, dict) for f in st.values()}
    others = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file() and str(p.relative_to(out))
                    not in ours)
    if others:
        raise AncError(f"{out}: an export of anc-audio with other files in it ({others[0]}"
                       f"{f' and {len(others) - 1} more' if len(others) > 1 else ''}): give a new or empty folder")


def _sofa_tmp(path):
    return path.with_name(f".{path.stem}.{os.getpid()}.tmp.sofa")  # sofar adds .sofa to a name without it


def _write_sofa(s, tmp, path):
    """Write the SOFA object `s` to the temporary file `tmp` (that then replaces `path`)."""
    try:
        _sofar().write_sofa(str(tmp), s, compression=4)
    except (OSError, RuntimeError) as exc:  # netCDF4 reports a full disk as "RuntimeError: NetCDF: HDF error"
        raise AncError(f"{path}: cannot write the SOFA file: {describe(exc)}") from None


def _wav_files(key, stages, out, rate):
    """A WAV file per stage and source, a column per mic (float32, full scale per full scale), and map.yaml, in
    a temporary folder beside `out` (checked by export before anything was written) that then replaces it."""
    import shutil

    sf = _soundfile()
    receivers, emitters = _labels(key)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        files = {}
        for s in _names(key):
            (tmp / s).mkdir(parents=True)
            ir = impulse_responses(stages[s].frequencies, stages[s].with_reference(), rate)
            files[s] = {}
            for e, label in enumerate(emitters):
                name = f"{s}/{_file_name(label)}.wav"
                sf.write(tmp / name, ir[:, :, e].astype(np.float32), rate, subtype="FLOAT")
                files[s][label.split(" (")[0]] = name
        mapping = {"written_by": WRITTEN_BY, "rig": key["name"], "samplerate_hz": rate,
                   "mics": _receivers(key), "stages": files}
        (tmp / MAP).write_text("# impulse responses (one column per mic, in the order of `mics`), time zero at the\n"
                               "# drive's first sample; full scale recorded per full scale of drive\n"
                               + yaml.safe_dump(plain(mapping), sort_keys=False))
    except Exception as exc:  # noqa: BLE001 - OSError, and libsndfile's own (LibsndfileError: "System error.")
        shutil.rmtree(tmp, ignore_errors=True)
        raise AncError(f"{out}: cannot write the WAV files: {describe(exc)}") from None
    return tmp


def _replace_folder(tmp, out):
    """The WAV folder `tmp` in place of `out` (an earlier export of ours with nothing else in it: checked)."""
    import shutil

    old = out.with_name(f".{out.name}.{os.getpid()}.old")
    try:
        if out.exists():
            os.replace(out, old)
        os.replace(tmp, out)
    except OSError as exc:
        raise AncError(f"{out}: cannot write the WAV files: {describe(exc)}") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    shutil.rmtree(old, ignore_errors=True)
    return out


def _file_name(label):
    """'actuator 3 (output 3)' -> 'actuator-03', 'primary (...)' -> 'primary'."""
    name = label.split(" (")[0]
    return f"actuator-{int(name.split()[1]):02d}" if name.startswith("actuator") else name


def _is_ours(folder):
    try:
        return yaml.safe_load((folder / MAP).read_text()).get("written_by") == WRITTEN_BY
    except (OSError, yaml.YAMLError, AttributeError):
        return False


# ------------------------------------------------------------------ in
def read_stages(path, rig):
    """The two stages (present, removed) that the measurements at `path` describe, on `rig`'s calibration grid:
    a .sofa file (GeneralTF-E or GeneralFIR-E) or a folder with a map.yaml of WAV impulse responses."""
    from .matching import rig_key

    path = Path(path)
    if path.name == MAP and path.is_file():  # the folder's map named instead of the folder
        path = path.parent
    if path.is_dir():
        stages = _read_wav(path, rig)
    elif not path.is_file():
        raise CalibrationError(f"{path}: no such file or folder")
    else:
        stages = _read_sofa(path, rig)
    key = rig_key(rig)
    return {name: check_stage(st, key, path) for name, st in stages.items()}


def _expect(rig):
    ch = rig.channels
    return len(ch.inner) + len(ch.outer) + (rig.control.source == "acoustic"), len(sources(rig))


def _read_sofa(path, rig):
    sofar = _sofar()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "SOFA file contained custom entries": ours
            s = sofar.read_sofa(str(path), verbose=False)
    except Exception as exc:  # noqa: BLE001 - netCDF4 and sofar raise many kinds for a damaged file
        raise CalibrationError(f"{path}: not a SOFA file anc-audio can read ({type(exc).__name__}: {exc})") from None
    from .matching import rig_key

    conv = s.GLOBAL_SOFAConventions
    order = _stage_order(getattr(s, "GLOBAL_ANCAudioMeasurements", None), path, stage_names(rig.calibration.stages))
    M = len(order)
    R, E = _expect(rig)
    grid = frequency_grid(rig)
    if conv == "GeneralTF-E":
        data = np.asarray(s.Data_Real) + 1j * np.asarray(s.Data_Imag)  # M R N E
        _check_shape(path, data.shape, R, E, rig, order)
        f = np.atleast_1d(np.asarray(s.N, float))
        rank = _rising(path, f)
        f, data = f[rank], data[:, :, rank]
        _check_band(path, f, grid)
        frf = [_on_grid(f, data[m].transpose(1, 0, 2), grid) for m in range(M)]
        noise = [np.full(frf[0].shape, np.nan)] * M
        if hasattr(s, "NoiseFloor") and np.shape(s.NoiseFloor) == data.shape and np.array_equal(f, grid):
            nf = np.asarray(s.NoiseFloor, float)[:, :, rank]
            noise = [np.where(nf[m] < 0, np.nan, nf[m]).transpose(1, 0, 2) for m in range(M)]
    elif conv == "GeneralFIR-E":
        ir = np.asarray(s.Data_IR, float)  # M R N E
        _check_shape(path, ir.shape, R, E, rig, order)
        rate = float(np.atleast_1d(s.Data_SamplingRate)[0])
        if not (np.isfinite(rate) and rate > 0):
            raise CalibrationError(f"{path}: Data.SamplingRate {rate:g} Hz is not a sampling rate")
        _check_band(path, np.array([0.0, rate / 2]), grid)
        _check_length(path, ir.shape[2], rate, grid)
        if not np.all(np.abs(ir) <= MAX_GAIN):
            m, r, n, e = np.argwhere(~(np.abs(ir) <= MAX_GAIN))[0]
            mics, emitters = _labels(rig_key(rig))
            raise CalibrationError(f"{path}: Data.IR of stage {order[m]}, {mics[r]}, {emitters[e]}, sample {n} is "
                                   f"{ir[m, r, n, e]}: not a measurement")
        delay = _delays(path, s, ir.shape)
        frf = [frequency_responses(ir[m].transpose(1, 0, 2), rate, grid)
               * np.exp(-2j * np.pi * grid[:, None, None] * delay[m][None] / rate) for m in range(M)]
        noise = [np.full(frf[0].shape, np.nan)] * M
    else:
        raise CalibrationError(f"{path}: SOFA convention {conv}: anc-audio reads GeneralTF-E and GeneralFIR-E")
    acoustic = rig.control.source == "acoustic"
    return {name: _split(_stage(name, grid, frf[i], noise[i], path), acoustic) for i, name in enumerate(order)}


def _rising(path, f):
    """The order that sorts another tool's frequencies N (rising); two equal ones are refused."""
    if not np.all(np.isfinite(f)):
        raise CalibrationError(f"{path}: N holds {f[~np.isfinite(f)][0]}: frequencies are finite numbers of Hz")
    order = np.argsort(f, kind="stable")
    same = np.flatnonzero(np.diff(f[order]) == 0)
    if same.size:
        raise CalibrationError(f"{path}: N holds {f[order][same[0]]:g} Hz twice: each frequency once")
    return order


def _delays(path, s, shape):
    """Data.Delay of a GeneralFIR-E file as (M, R, E) samples, each impulse response's time zero that many
    samples before its first sample (SOFA's "broadband delay"; anc-audio writes zeros)."""
    M, R, _, E = shape
    raw = np.asarray(getattr(s, "Data_Delay", 0.0), float)
    try:
        delay = np.broadcast_to(raw if raw.ndim == 3 or raw.size == 1 else raw[None, None, None], (M, R, E))
    except ValueError:
        raise CalibrationError(f"{path}: Data.Delay of shape {raw.shape}: expected one delay per measurement, "
                               f"receiver and emitter ({M}, {R}, {E}), or a value broadcast to them") from None
    if not np.all(np.isfinite(delay)) or np.any(delay < 0):
        raise CalibrationError(f"{path}: Data.Delay holds {delay[~(np.isfinite(delay) & (delay >= 0))][0]}: "
                               "delays are samples, finite and not negative")
    return delay


def _check_length(where, frames, rate, grid):
    """Impulse responses long enough to resolve the calibration grid's step (its frequencies apart)."""
    step = float(np.median(np.diff(grid))) if len(grid) > 1 else float(grid[0])  # (as impulse_responses: a tone
    # off the grid adds a closer frequency, not a finer step)
    need = int(np.ceil(rate / step))
    if frames < need:
        raise CalibrationError(f"{where}: impulse responses of {frames} samples at {rate:g} Hz: the calibration "
                               f"grid's {step:g} Hz steps need at least {need} ({need / rate:.3g} s)")


def _names(key):
    """The stored stage names of a rig key: present, removed, and A-B-A's repeat."""
    return stage_names(key["calibration"].get("stages", STAGES))


def _stage_order(attribute, path, names):
    if attribute is None:
        return names  # another tool's file: the measurements in anc-audio's order, as docs/commands/identify.md says
    order = tuple(x.strip() for x in str(attribute).split(","))
    if sorted(order) != sorted(names):
        raise CalibrationError(f"{path}: GLOBAL_ANCAudioMeasurements {attribute!r}: expected the {len(names)} stages "
                               f"{', '.join(names)} in some order")
    return order


def _check_shape(path, shape, R, E, rig, names):
    M, r, _, e = shape
    if M != len(names):
        raise CalibrationError(f"{path}: {M} measurements: rig {rig.name} needs {len(names)}, "
                               f"{', '.join(names)} (calibration.stages)")
    if r != R:
        raise CalibrationError(f"{path}: {r} receivers, rig {rig.name} has {R} mics (inner and outer"
                               + (", then the reference mic)" if rig.control.source == "acoustic" else ")"))
    if e != E:
        raise CalibrationError(f"{path}: {e} emitters, rig {rig.name} has {E} sources (the actuators and the primary)")


def _check_band(path, f, grid):
    if f.min() > grid[0] + 1e-6 or f.max() < grid[-1] - 1e-6:
        raise CalibrationError(f"{path}: frequencies {f.min():g}-{f.max():g} Hz do not cover the rig's calibration "
                               f"band {grid[0]:g}-{grid[-1]:g} Hz")


def _on_grid(f, frf, grid):
    """FRFs (F' x ...) at frequencies `f` on the rig's `grid`: taken where the grid's frequencies are in `f`,
    else interpolated linearly in real and imaginary parts after each path's bulk delay is taken out."""
    from ..dsp.spectral import bulk_delay

    idx = np.searchsorted(f, grid)
    idx = np.clip(idx, 0, len(f) - 1)
    if np.allclose(f[idx], grid, atol=1e-6):
        return frf[idx]
    flat = frf.reshape(len(f), -1)
    out = np.empty((len(grid), flat.shape[1]), complex)
    for j in range(flat.shape[1]):
        d = bulk_delay(flat[:, [j]], f, 1.0e4)  # in samples at 10 kHz: only to flatten the phase
        spin, back = np.exp(2j * np.pi * f * d / 1.0e4), np.exp(-2j * np.pi * grid * d / 1.0e4)
        y = flat[:, j] * spin
        out[:, j] = (np.interp(grid, f, y.real) + 1j * np.interp(grid, f, y.imag)) * back
    return out.reshape((len(grid),) + frf.shape[1:])


def _stage(name, grid, frf, noise, path):
    st = Stage(name, grid, frf, noise, np.full(frf.shape[2], np.nan))
    st.notes.append(f"{name}: imported from {path}")
    return st


def _read_wav(folder, rig):
    sf = _soundfile()
    map_path = folder / MAP
    try:
        mapping = yaml.safe_load(map_path.read_text())
    except FileNotFoundError:
        raise CalibrationError(f"{folder}: no {MAP}: a folder of WAV impulse responses needs one (see "
                               "docs/commands/identify.md)") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise CalibrationError(f"{map_path}: damaged ({type(exc).__name__}: {exc})") from None
    if not isinstance(mapping, dict):
        raise CalibrationError(f"{map_path}: is not a mapping of keys (mics, stages: see docs/commands/identify.md)")
    if not isinstance(mapping.get("stages"), dict):
        raise CalibrationError(f"{map_path}: stages: missing: a mapping of present and removed to the WAV files")
    ch = rig.channels
    mics = list(ch.inner + ch.outer) + ([ch.reference] if rig.control.source == "acoustic" else [])
    order = mapping.get("mics", mics)
    if not isinstance(order, list) or not all(isinstance(c, int) and not isinstance(c, bool) for c in order) \
            or sorted(order) != sorted(mics):
        raise CalibrationError(f"{map_path}: mics: {order!r} must list the rig's {len(mics)} mic inputs "
                               f"({', '.join(map(str, mics))}) in the files' column order")
    cols = [order.index(c) for c in mics]
    names = [e.name.split(" (")[0] for e in sources(rig)]
    grid = frequency_grid(rig)
    wanted = stage_names(rig.calibration.stages)
    extra = [str(k) for k in mapping["stages"] if k not in wanted]
    if extra:
        raise CalibrationError(f"{map_path}: stages.{extra[0]}: not a stage of rig {rig.name} (stages: "
                               f"{', '.join(wanted)})")
    out, frames = {}, None
    for s in wanted:
        files = mapping["stages"].get(s)
        if not isinstance(files, dict):
            raise CalibrationError(f"{map_path}: stages.{s}: missing: a mapping of each source to its WAV file")
        extra = [str(k) for k in files if k not in names]
        if extra:
            raise CalibrationError(f"{map_path}: stages.{s}.{extra[0]}: rig {rig.name} has no such source (sources: "
                                   f"{', '.join(names)})")
        frf = np.zeros((len(grid), len(mics), len(names)), complex)
        for e, name in enumerate(names):
            if name not in files:
                raise CalibrationError(f"{map_path}: stages.{s}.{name}: missing (sources: {', '.join(names)})")
            wav = folder / str(files[name])
            if not wav.is_file():
                raise CalibrationError(f"{map_path}: stages.{s}.{name}: {wav}: no such file")
            try:
                ir, rate = sf.read(str(wav), dtype="float64", always_2d=True)
            except Exception as exc:  # noqa: BLE001 - libsndfile's errors come as several kinds
                raise CalibrationError(f"{wav}: cannot read the WAV file ({type(exc).__name__}: {exc})") from None
            if ir.shape[1] != len(mics):
                raise CalibrationError(f"{wav}: {ir.shape[1]} channels, rig {rig.name} has {len(mics)} mics")
            _check_band(wav, np.array([0.0, rate / 2]), grid)
            if frames is not None and ir.shape[0] != frames[0]:
                raise CalibrationError(f"{wav}: {ir.shape[0]} frames, {frames[1]} has {frames[0]}: the impulse "
                                       "responses of one measurement are all as long (a file cut short?)")
            frames = frames or (ir.shape[0], wav)
            _check_length(wav, ir.shape[0], rate, grid)
            if not np.all(np.abs(ir) <= MAX_GAIN):
                n, c = np.argwhere(~(np.abs(ir) <= MAX_GAIN))[0]
                raise CalibrationError(f"{wav}: sample {n} of column {c + 1} is {ir[n, c]}: not a measurement")
            frf[:, :, e] = frequency_responses(ir[:, cols], rate, grid)
        out[s] = _split(_stage(s, grid, frf, np.full(frf.shape, np.nan), folder), rig.control.source == "acoustic")
    return out
