"""Issue 27, as properties (hypothesis): random rig files, event files, option values and damaged SOFA, WAV and
npz files thrown at the commands' doors. None gives a traceback (an error is one line, ``anc-audio: error:``,
exit status 1), none writes a calibration with a value that is not finite, and none changes a file it was not
asked to write. Derandomised: CI runs the same examples every time (a failure names its example)."""

import copy
import hashlib
import math
import os
import shutil

import numpy as np
import pytest
import yaml
from conftest import SPHERE_RIG
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from anc_audio import cli
from anc_audio.calibration import identify_from, store
from anc_audio.calibration.exchange import export
from anc_audio.errors import AncError

SETTINGS = dict(deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                          HealthCheck.too_slow])

JUNK = st.one_of(
    st.none(), st.booleans(), st.integers(-10**12, 10**12),
    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0, -1, 1e-300, 1e300, "1-3", "auto", ""]),
    st.text(max_size=12), st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4),
    st.dictionaries(st.sampled_from(["shape", "radius", "x", "arc", "point"]), st.integers(-5, 5), max_size=2))


def _paths(d, prefix=()):
    """Every key path of nested mappings `d`."""
    for k, v in d.items():
        yield prefix + (k,)
        if isinstance(v, dict):
            yield from _paths(v, prefix + (k,))


RIG_PATHS = sorted(_paths(SPHERE_RIG))


def _tree(folder):
    """Every file under `folder` (links as links) and a hash of its bytes."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_symlink():
            out[str(p)] = "link:" + os.readlink(p)
        elif p.is_file():
            out[str(p)] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _main(capsys, *argv):
    try:
        code = cli.main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    if code:  # one line, in the command line's own form (a traceback would not get here: it raises)
        assert code == 1 and err.count("\n") == 1 and err.startswith("anc-audio: error: "), err
    return code, err


def _finite_calibration(folder, rig):
    cal = store.load(folder, rig)
    for a in (cal.G, cal.H_i, cal.H_p, cal.H, *(f.taps for f in cal.firs.values())):
        assert np.all(np.isfinite(a))
    assert cal.estimation_error is None or math.isfinite(cal.estimation_error)


# ------------------------------------------------------------------ rig files
@settings(max_examples=150, **SETTINGS)
@given(st.lists(st.tuples(st.sampled_from(RIG_PATHS), st.one_of(JUNK, st.just("<delete>"))), min_size=1,
                max_size=4),
       st.lists(st.text(min_size=1, max_size=8), max_size=1))
def test_random_rig_files_give_one_line_or_a_rig(tmp_path, capsys, changes, unknown):
    d = copy.deepcopy(SPHERE_RIG)
    for path, value in changes:
        node = d
        for k in path[:-1]:
            node = node.get(k) if isinstance(node, dict) else None
        if not isinstance(node, dict):
            continue
        if value == "<delete>":
            node.pop(path[-1], None)
        else:
            node[path[-1]] = value
    for k in unknown:
        d.setdefault("control", {})
        if isinstance(d["control"], dict):
            d["control"][k] = 1
    rig = tmp_path / "r.yaml"
    rig.write_text(yaml.safe_dump(d))
    before = rig.read_bytes()
    code, err = _main(capsys, "check", rig, "--json", tmp_path / "c.json")
    assert rig.read_bytes() == before
    if code:
        assert err.startswith(f"anc-audio: error: {rig}") or "--json" in err


def test_a_rig_file_of_junk_bytes_is_one_line(tmp_path, capsys):
    for data in (b"\x00\x01\x02", b"\xff\xfe not utf-8", b"[1, 2", b"- a\n- b\n", b"", b"name: [unclosed"):
        (tmp_path / "r.yaml").write_bytes(data)
        code, err = _main(capsys, "check", tmp_path / "r.yaml")
        assert code == 1


# ------------------------------------------------------------------ event files
EVENT = st.fixed_dictionaries(
    {"at_s": st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 100), st.text(max_size=3))},
    optional={"event": st.one_of(st.sampled_from(["dead_mic", "stuck_mic", "clipping", "remove_body", "insert_body",
                                                  "temperature", "xrun", "clear_faults", "primary_frequency",
                                                  "primary_off", "primary_on", "explode"]), JUNK),
              "channel": st.one_of(st.integers(-2, 12), JUNK), "celsius": JUNK, "hz": JUNK, "over_s": JUNK,
              "offset_m": JUNK, "gain_db": JUNK, "noise_dbfs": JUNK, "colour": JUNK})


@settings(max_examples=200, **SETTINGS)
@given(st.one_of(st.lists(EVENT, max_size=4), JUNK))
def test_random_event_files_give_one_line_or_events(make_rig, tmp_path, events):
    from anc_audio.backends import events as ev

    path = tmp_path / "ev.yaml"
    path.write_text(yaml.safe_dump(events))
    try:
        loaded = ev.load(path, make_rig())
    except AncError as exc:
        assert "\n" not in str(exc) and str(exc).startswith(str(path))
        return
    for e in loaded:  # what loads is what a run can apply: finite times and values
        assert math.isfinite(e.at_s) and e.at_s >= 0


# ------------------------------------------------------------------ option values
NUMERIC = [("run", "R", "--duration"), ("run", "R", "--before"), ("run", "R", "--after"), ("run", "R", "--step"),
           ("run", "R", "--temperature"), ("identify", "C", "--lambda"), ("calibrate", "R", "--lambda"),
           ("probe", "R", "--calibrator"), ("probe", "R", "--calibrator-hz"), ("study", "R", "--frequency"),
           ("study", "R", "--effort"), ("study", "R", "--workers"), ("study", "R", "--inner-subset"),
           ("bench", "--block"), ("bench", "--update"), ("bench", "--repeats"), ("bench", "--taps"),
           ("sim-jack", "R", "--duration")]


@settings(max_examples=300, **SETTINGS)
@given(st.sampled_from(NUMERIC), st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                                           st.integers(-10**9, 10**9).map(str), st.text(max_size=6),
                                           st.sampled_from(["nan", "inf", "-inf", "1e400", "0", "-0", "1e-400"])))
def test_numeric_options_are_a_finite_number_in_range_or_one_line(capsys, option, value):
    parser = cli.build_parser()
    try:
        args = parser.parse_args([*option, value])
    except SystemExit as exc:
        err = capsys.readouterr().err
        assert exc.code == 1 and err.count("\n") == 1 and err.startswith("anc-audio: error: "), err
        return
    got = getattr(args, option[-1].lstrip("-").replace("-", "_").replace("lambda", "lam"))
    for v in got if isinstance(got, list) else [got]:
        assert isinstance(v, str) or math.isfinite(v)


# ------------------------------------------------------------------ damaged measurements
@pytest.fixture
def exported(calibrated, tmp_path):
    """The calibrated fixture exported: (rig, SOFA TF, SOFA FIR, WAV folder)."""
    rig, backend, cal = calibrated
    sofa, ir = export(tmp_path / "cal", sofa=tmp_path / "m.sofa")
    (wav,) = export(tmp_path / "cal", wav=tmp_path / "w")
    return rig, sofa, ir, wav


DAMAGE = st.sampled_from([np.nan, np.inf, -np.inf, 0.0, 1e300, -1e300, 1e-300])


def _import_is_refused_or_finite(rig, source, out, keep):
    """identify --from `source`: an AncError (one line) or a finite calibration in `out`; nothing in `keep`
    (a folder) changed but `out`."""
    before = {k: v for k, v in _tree(keep).items() if not k.startswith(str(out))}
    try:
        identify_from(source, rig, out, figures=False, say=lambda line: None)
    except AncError as exc:
        assert "\n" not in str(exc)
        assert not out.exists() or store.is_ours(out)
    else:
        _finite_calibration(out, rig)
    assert {k: v for k, v in _tree(keep).items() if not k.startswith(str(out))} == before


@settings(max_examples=25, **SETTINGS)
@given(st.lists(st.tuples(st.sampled_from(["Data_Real", "Data_Imag", "NoiseFloor", "N"]), st.integers(0, 10**6),
                          DAMAGE), min_size=1, max_size=3), st.booleans())
def test_damaged_sofa_files_are_refused_or_give_a_finite_calibration(exported, tmp_path, damage, fir):
    import sofar

    rig, sofa, ir, wav = exported
    s = sofar.read_sofa(str(ir if fir else sofa), verbose=False)
    for name, at, value in damage:
        name = "Data_IR" if fir and name != "N" else name
        if fir and name == "N":
            continue
        a = np.array(getattr(s, name), float)
        a.flat[at % a.size] = value
        setattr(s, name, a)
    bad = tmp_path / "bad.sofa"
    sofar.write_sofa(str(bad), s)
    out = tmp_path / "imp"
    shutil.rmtree(out, ignore_errors=True)
    _import_is_refused_or_finite(rig, bad, out, tmp_path)


@settings(max_examples=20, **SETTINGS)
@given(st.sampled_from(["present", "removed"]), st.integers(0, 3), st.one_of(
    st.tuples(st.just("value"), st.integers(0, 10**6), DAMAGE), st.tuples(st.just("cut"), st.integers(0, 9599)),
    st.tuples(st.just("bytes"), st.integers(0, 10**6), st.binary(min_size=1, max_size=64))))
def test_damaged_wav_files_are_refused_or_give_a_finite_calibration(exported, tmp_path, stage, source, damage):
    import soundfile as sf

    rig, sofa, ir, wav = exported
    w = tmp_path / "wd"
    shutil.rmtree(w, ignore_errors=True)
    shutil.copytree(wav, w)
    f = sorted((w / stage).glob("*.wav"))[source]
    if damage[0] == "bytes":  # the file's bytes overwritten somewhere (its header, or its samples)
        raw = bytearray(f.read_bytes())
        at = damage[1] % len(raw)
        raw[at:at + len(damage[2])] = damage[2]
        f.write_bytes(bytes(raw[:len(raw)]))
    else:
        x, rate = sf.read(f, always_2d=True)
        if damage[0] == "cut":
            x = x[:damage[1]]
        else:
            x.flat[damage[1] % x.size] = damage[2]
        sf.write(f, x, rate, subtype="FLOAT")
    out = tmp_path / "imp"
    shutil.rmtree(out, ignore_errors=True)
    _import_is_refused_or_finite(rig, w, out, tmp_path)


@settings(max_examples=20, **SETTINGS)
@given(st.sampled_from(["paths.npz", "stage-present.npz", "stage-removed.npz"]), st.one_of(
    st.tuples(st.just("value"), st.sampled_from(["G", "H_i", "H_p", "H", "G:taps", "H_i:taps", "frf", "noise",
                                                 "frequencies"]), st.integers(0, 10**6), DAMAGE),
    st.tuples(st.just("truncate"), st.integers(0, 10**7))))
def test_damaged_npz_files_are_one_line_or_a_finite_calibration(calibrated, tmp_path, capsys, name, damage):
    rig, backend, cal = calibrated
    c = tmp_path / "work"  # a fresh copy of the calibration for each example
    shutil.rmtree(c, ignore_errors=True)
    shutil.copytree(tmp_path / "cal", c)
    path = c / name
    if damage[0] == "truncate":
        raw = path.read_bytes()
        path.write_bytes(raw[:damage[1] % len(raw)])
    else:
        with np.load(path) as z:
            data = {k: z[k] for k in z.files}
        if damage[1] not in data:
            return
        a = np.array(data[damage[1]])
        if a.dtype.kind not in "fc" or a.size == 0:
            return
        a.flat[damage[2] % a.size] = damage[3]
        data[damage[1]] = a
        np.savez(path, **data)
    asked = (str(tmp_path / "x.sofa"), str(tmp_path / "x-ir.sofa"))  # what export is asked to write
    outside = {k: v for k, v in _tree(tmp_path).items() if not k.startswith(str(c)) and k not in asked}
    for argv in (("identify", c), ("export", c, "--sofa", tmp_path / "x.sofa")):
        code, err = _main(capsys, *argv)
        if code == 0 and argv[0] == "identify":
            _finite_calibration(c, rig)
    try:
        store.load(c, rig)
    except AncError as exc:
        assert "\n" not in str(exc)
    else:
        _finite_calibration(c, rig)
    now = {k: v for k, v in _tree(tmp_path).items() if not k.startswith(str(c)) and k not in asked}
    assert now == outside  # nothing else changed
