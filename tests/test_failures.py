"""The hostile paths: nothing of the user's lost, one-line errors, no hang, the loudspeakers faded."""

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import SPHERE_RIG

from anc_audio import cli
from anc_audio import rig as rigs
from anc_audio.backends import open_backend
from anc_audio.backends.stream import Watchdog
from anc_audio.calibration import calibrate, identify_folder, matching, measure, store
from anc_audio.control import kernels
from anc_audio.control.controller import FADE_S
from anc_audio.dsp.multirate import control_lowpass
from anc_audio.errors import CalibrationError, DeviceError, RigError

FAST = {"calibration__sweep_s": 1.0, "calibration__tail_s": 0.3}
RIGS = Path(__file__).resolve().parent.parent / "rigs"


def _cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "anc_audio", *map(str, args)], capture_output=True, text=True,
                          **kw)


@pytest.fixture
def sphere_file(tmp_path, scene_cache):
    """The sphere rig as a file, its scene cache beside it (for commands run as processes)."""
    d = dict(SPHERE_RIG, calibration={"sweep_s": 1.0, "tail_s": 0.3})
    path = tmp_path / "sphere-test.yaml"
    path.write_text(yaml.safe_dump(d))
    os.symlink(scene_cache, tmp_path / "cache")
    return path


def no_takes(monkeypatch):
    """Make any take fail the test: a refusal must come before the measurement."""
    def stage(self, name):
        raise AssertionError("measured before refusing")

    monkeypatch.setattr(measure.Measurement, "stage", stage)


# ------------------------------------------------------------------ data loss
def test_calibrate_replaces_only_a_calibration_folder(make_rig, scene_cache, tmp_path, monkeypatch):
    rig = make_rig(**FAST)
    backend = open_backend(rig, cache_dir=scene_cache)
    data = tmp_path / "data"
    (data / "sub").mkdir(parents=True)
    (data / "notes.txt").write_text("mine")
    (data / "sub" / "important.wav").write_bytes(b"RIFF")
    afile = tmp_path / "afile.txt"
    afile.write_text("mine too")
    no_takes(monkeypatch)
    with pytest.raises(CalibrationError) as info:
        calibrate(rig, backend, data)
    assert str(info.value) == (f"{data}: a folder that anc-audio did not write (no calibration.yaml of its own): "
                               "nothing in it is replaced; give an empty or new folder, or a calibration's")
    with pytest.raises(CalibrationError, match=r"afile.txt: not a calibration folder \(a file\): give another --out"):
        calibrate(rig, backend, afile)
    assert (data / "notes.txt").read_text() == "mine" and (data / "sub" / "important.wav").read_bytes() == b"RIFF"
    assert afile.read_text() == "mine too"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile.txt", "data"]  # nothing hidden left either
    # the command says it in one line, exit status 1
    monkeypatch.setattr(cli, "load_rig", lambda name: rig)
    monkeypatch.setattr(cli, "_backend", lambda args, r, **kw: backend)
    with pytest.raises(SystemExit) as code:
        cli.main(["calibrate", "sphere-test", "--out", str(data), "--yes"])
    assert code.value.code == 1


def test_a_calibration_folder_and_an_empty_one_are_taken(calibrated, tmp_path):
    rig, backend, cal = calibrated
    store.check_out(tmp_path / "cal")  # anc-audio's own
    (tmp_path / "empty").mkdir()
    store.check_out(tmp_path / "empty")
    assert yaml.safe_load((tmp_path / "cal" / "calibration.yaml").read_text())["written_by"] == "anc-audio"


@pytest.mark.parametrize("name", ["", "../../escape/x", ".", "..", "a/b", "a b", "caf\u00e9"])
def test_a_rig_name_is_a_folder_name(make_rig, name):
    with pytest.raises(RigError) as info:
        make_rig(name=name) if name else make_rig(name="")
    assert str(info.value).endswith(f"name: {name!r}: a rig name names its calibration folder: letters, digits "
                                    "and . _ - only (not empty, not . or ..)")


def test_a_rig_name_with_dots_and_dashes_is_fine(make_rig):
    assert make_rig(name="lab-3.v2_x").name == "lab-3.v2_x"


def test_the_leftovers_of_a_killed_write_are_removed_by_the_next(calibrated, tmp_path):
    """calibrate SIGKILLed while writing its folder (here: after the first file), then calibrated again."""
    rig, backend, cal = calibrated
    out = tmp_path / "cal"
    script = f"""
import os, signal, sys
sys.path.insert(0, {str(Path(__file__).parent)!r})
import numpy as np
from anc_audio.calibration import identify_folder, store
real = store._write_npz
def write_then_die(path, payload, compress=True):
    real(path, payload, compress)
    os.kill(os.getpid(), signal.SIGKILL)
store._write_npz = write_then_die
identify_folder({str(out)!r}, figures=False)
"""
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert res.returncode == -signal.SIGKILL, res.stderr
    left = [p for p in tmp_path.iterdir() if p.name.startswith(".cal.")]
    assert len(left) == 1 and left[0].name.startswith(".cal.tmp-")
    # a user's own hidden folder of a similar name is not ours: it stays
    mine = tmp_path / ".cal.mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    size = sum(f.stat().st_size for f in left[0].iterdir()) / (1 << 20)
    said = []
    identify_folder(out, figures=False, say=said.append)
    assert said == [f"{out}: removed {left[0].name} ({size:.0f} MB), left by an interrupted write"]
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".cal.")) == [".cal.mine"]
    assert store.load(out, rig).estimation_error == pytest.approx(cal.estimation_error)


def test_a_calibration_moved_aside_by_a_killed_write_is_put_back(calibrated, tmp_path):
    rig, backend, cal = calibrated
    out = tmp_path / "cal"
    aside = tmp_path / ".cal.old-999999999-abc123"  # killed between its two renames: out is gone
    os.replace(out, aside)
    said = store.clean_leftovers(out)
    assert said == [f"{out}: put back the calibration that an interrupted write had moved to {aside.name}"]
    assert store.load(out, rig).estimation_error == pytest.approx(cal.estimation_error)


def test_a_stored_calibration_reads_its_raw_recordings_only_when_asked(make_rig, scene_cache, tmp_path, monkeypatch):
    """A run needs the paths, not the takes (about 290 MB per stage of paper-config3 with keep_raw)."""
    rig = make_rig(**FAST)
    backend = open_backend(rig, cache_dir=scene_cache)
    cal = calibrate(rig, backend, tmp_path / "cal", figures=False, say=lambda line: None)  # the takes in memory
    reads = []
    real = np.lib.npyio.NpzFile.__getitem__

    def spy(self, key):
        reads.append(key)
        return real(self, key)

    monkeypatch.setattr(np.lib.npyio.NpzFile, "__getitem__", spy)
    loaded = store.load(tmp_path / "cal", rig, backend)
    assert reads and not [k for k in reads if k.startswith("recording:")]
    rec = loaded.stages["present"].recordings
    assert isinstance(rec, store.StoredRecordings) and set(rec) == set(cal.stages["present"].recordings)
    take = next(iter(rec))
    assert np.array_equal(rec[take], cal.stages["present"].recordings[take])
    assert [k for k in reads if k.startswith("recording:")] == [f"recording:{take}"]
    # the room a rewrite needs, from the file's table of contents (the arrays' headers: 128 bytes each)
    assert 0 <= store.planned_bytes(loaded.stages) - store.planned_bytes(cal.stages) <= 2 * 128 * len(rec)
    # and a rewrite of the folder from the loaded stages keeps every take
    store.write(tmp_path / "again", matching.rig_key(rig), loaded.stages, loaded, figures=False)
    again = store.load(tmp_path / "again", rig).stages["removed"].recordings
    assert all(np.array_equal(again[t], cal.stages["removed"].recordings[t]) for t in again)


@pytest.mark.parametrize("umask", [0o022, 0o002])
def test_new_calibration_folders_follow_the_umask(calibrated, tmp_path, umask):
    rig, backend, cal = calibrated
    old = os.umask(umask)
    try:
        store.write(tmp_path / "new", matching.rig_key(rig), cal.stages, cal, figures=False)
    finally:
        os.umask(old)
    assert (tmp_path / "new").stat().st_mode & 0o777 == 0o777 & ~umask
    assert (tmp_path / "new" / "paths.npz").stat().st_mode & 0o777 == 0o666 & ~umask


# ------------------------------------------------- errors found before the work
@pytest.fixture
def readonly_dir(tmp_path):
    """A folder nobody may write, root included (a read-only file system where the test may mount one)."""
    path = tmp_path / "ro"
    path.mkdir()
    if os.geteuid() != 0:
        path.chmod(0o555)
        yield path
        path.chmod(0o755)
        return
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(path)],
                      capture_output=True).returncode != 0:
        pytest.skip("root, and cannot mount a read-only file system here")
    yield path
    subprocess.run(["umount", str(path)])


def test_a_read_only_destination_is_refused_before_measuring(make_rig, scene_cache, readonly_dir, monkeypatch):
    rig = make_rig(**FAST)
    backend = open_backend(rig, cache_dir=scene_cache)
    no_takes(monkeypatch)
    with pytest.raises(CalibrationError, match=f"^{readonly_dir}: cannot write the calibration folder there: "):
        calibrate(rig, backend, readonly_dir / "cal")


def test_too_little_free_space_is_refused_before_measuring(make_rig, scene_cache, tmp_path, monkeypatch):
    rig = make_rig(**FAST)
    backend = open_backend(rig, cache_dir=scene_cache)
    m = measure.Measurement(rig, backend, print)
    # the estimate: every take's recording (keep_raw) and the FRFs, per stage
    frames = (1 + 4) * (48000 + int(0.3 * 48000))  # the noise take, 3 actuators and the primary
    assert m.planned_bytes() == frames * 8 * 4 + len(m.frequencies) * 7 * 4 * 24
    no_takes(monkeypatch)
    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage._replace(free=5 << 20))
    with pytest.raises(CalibrationError, match=r": 5 MB free, the calibration folder .*cal needs about \d+ MB: "
                                               "free some space or choose another place$"):
        calibrate(rig, backend, tmp_path / "cal")


def test_a_failed_final_write_keeps_the_measurement_for_identify(make_rig, scene_cache, tmp_path, monkeypatch):
    rig = make_rig(**FAST)
    backend = open_backend(rig, cache_dir=scene_cache)
    out = tmp_path / "cal"
    real = store.write

    def disk_full_at(target):
        def write(dest, *a, **kw):
            if Path(dest) == target:
                raise OSError(errno.ENOSPC, "No space left on device")
            return real(dest, *a, **kw)
        return write

    monkeypatch.setattr(store, "write", disk_full_at(out))
    monkeypatch.chdir(tmp_path)
    with pytest.raises(CalibrationError) as info:
        calibrate(rig, backend, out, figures=False)
    msg = str(info.value)
    rescued = Path(msg.split(" in ")[-1].split(":")[0])
    assert msg == (f"{out}: cannot write the calibration (No space left on device); the measurement is kept in "
                   f"{rescued}: anc-audio identify {rescued} completes it")
    assert rescued.parent == tmp_path and rescued.name.startswith("cal-rescued-")
    cal = identify_folder(rescued, figures=False, say=print)
    assert store.load(rescued, rig, backend).estimation_error == cal.estimation_error < 0.5


def test_a_run_checks_its_folder_first_and_keeps_its_summary_when_the_log_fails(calibrated, tmp_path,
                                                                                monkeypatch, capsys):
    rig, backend, cal = calibrated
    monkeypatch.setattr(cli, "load_rig", lambda name: rig)
    monkeypatch.setattr(cli, "_backend", lambda args, r, **kw: backend)
    (tmp_path / "runs").write_text("a file where the run folder goes")
    args = ["run", "sphere-test", "--calibration", str(tmp_path / "cal"), "--duration", "9", "--before", "2",
            "--no-display", "--json", str(tmp_path / "run.json")]
    t0 = time.perf_counter()
    with pytest.raises(SystemExit):
        cli.main(args + ["--out", str(tmp_path / "runs")])
    assert time.perf_counter() - t0 < 5  # refused before 9 s of audio
    assert "runs: a file, not a folder: the run folder" in capsys.readouterr().err
    from anc_audio import monitor

    def fail(result, folder):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(monitor, "write_records", fail)
    with pytest.raises(SystemExit):
        cli.main(args + ["--out", str(tmp_path / "ok")])
    err = capsys.readouterr().err.splitlines()
    assert err[-1].startswith("anc-audio: error: ") and err[-1].endswith(
        ": cannot write the log and the figure: No space left on device (the summary above and --json are complete)")
    s = json.loads((tmp_path / "run.json").read_text())
    assert s["log"] is None and s["reduction_db"]["measured_mean"] > 3


def test_a_take_with_nan_or_inf_is_retaken_like_one_with_an_xrun(make_rig, scene_cache, tmp_path):
    """No interface records a NaN; a simulated one marks a period it could not compute so (sim-jack)."""
    rig = make_rig(**FAST)
    backend = open_backend(rig, cache_dir=scene_cache)
    sim = backend.simulator
    real, calls = sim.process, {"n": 0}

    def glitch(dac):
        out = real(dac)
        calls["n"] += 1
        if calls["n"] == 40:  # inside the first sweep's take
            out[:, 0] = np.nan
        return out

    sim.process = glitch
    cal = calibrate(rig, backend, tmp_path / "cal", figures=False, say=print)
    assert any(n.endswith("256 frames of NaN or Inf, retaken") for n in cal.notes), cal.notes
    assert np.all(np.isfinite(cal.G))


def test_probe_retakes_after_an_xrun_as_calibrate_does_then_names_the_take(make_rig, scene_cache):
    """`calibration.retakes` governs probe's takes too: a take that keeps an xrun is retaken that many
    times (a busy machine), then refused in one line naming the take."""
    from anc_audio.probe import probe

    rig = make_rig(**FAST, calibration__retakes=3)
    backend = open_backend(rig, cache_dir=scene_cache)
    real, takes = backend.simulator.take_xrun, {"spoiled": 3}

    def xrun_in_the_first_takes():  # one block dropped in each of the first three takes
        if takes["spoiled"] and not backend.simulator.xrun_taken:
            backend.simulator.xrun_taken = True
            takes["spoiled"] -= 1
            return True
        return real()

    backend.simulator.xrun_taken = False
    backend.simulator.take_xrun = xrun_in_the_first_takes
    real_stream = backend.stream

    def stream(*args, **kwargs):  # a new take: a new xrun may come
        backend.simulator.xrun_taken = False
        return real_stream(*args, **kwargs)

    backend.stream = stream
    assert probe(rig, backend, prompt=lambda message: None)["mismatches"] == []
    assert takes["spoiled"] == 0
    takes["spoiled"] = 4
    with pytest.raises(DeviceError, match=r"^take 'silence': xruns in all 4 attempts: raise device.blocksize or "
                                          r"close other audio programs$"):
        probe(rig, backend, prompt=lambda message: None)


def test_a_json_file_that_cannot_be_written_is_refused_first(tmp_path):
    res = _cli("check", "paper-config3", "--json", tmp_path / "no" / "such" / "x.json")
    assert res.returncode == 1
    assert res.stderr == f"anc-audio: error: {tmp_path / 'no' / 'such'}: no such folder for the --json file " \
                         f"{tmp_path / 'no' / 'such' / 'x.json'}\n"


# ------------------------------------------------------------ damaged files
def _damage(folder, name, how):
    path = folder / name
    if how == "truncated":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif how == "random":
        path.write_bytes(np.random.default_rng(0).bytes(4000))
    elif how == "pickled":
        with np.load(path) as z:
            d = {k: z[k] for k in z.files}
        d["G"] = np.array([{"evil": 1}], dtype=object)
        np.savez(path, **d)
    return path


@pytest.mark.parametrize("how", ["truncated", "random", "pickled"])
def test_a_damaged_paths_file_is_one_line_naming_identify(calibrated, tmp_path, how):
    rig, backend, cal = calibrated
    path = _damage(tmp_path / "cal", "paths.npz", how)
    with pytest.raises(CalibrationError) as info:
        store.load(tmp_path / "cal", rig)
    msg = str(info.value)
    assert msg.startswith(f"{path}: damaged (") and msg.endswith(
        f"): anc-audio identify {tmp_path / 'cal'} rebuilds it from the stages") and "\n" not in msg
    cal2 = identify_folder(tmp_path / "cal", figures=False)  # which it does
    assert store.load(tmp_path / "cal", rig).estimation_error == cal2.estimation_error


def test_a_damaged_stage_or_yaml_is_one_line_naming_the_fix(calibrated, tmp_path):
    rig, backend, cal = calibrated
    folder = tmp_path / "cal"
    shutil.copytree(folder, tmp_path / "cal2")
    path = _damage(folder, "stage-present.npz", "truncated")
    for call in (lambda: store.load(folder, rig), lambda: identify_folder(folder, figures=False)):
        with pytest.raises(CalibrationError, match=f"^{path}: damaged .*: anc-audio calibrate --stage present "
                                                   "measures it again$"):
            call()
    meta_path = tmp_path / "cal2" / "calibration.yaml"
    meta = yaml.safe_load(meta_path.read_text())
    del meta["rig"]["channels"]
    meta_path.write_text(yaml.safe_dump(meta))
    with pytest.raises(CalibrationError, match=r"calibration.yaml: damaged \(no rig.channels\): run anc-audio "
                                               "calibrate again"):
        store.load(tmp_path / "cal2", rig)
    meta_path.write_bytes(b"\xff\xfe garbage")
    with pytest.raises(CalibrationError, match=r"calibration.yaml: damaged \(UnicodeDecodeError"):
        store.load(tmp_path / "cal2", rig)
    res = _cli("identify", tmp_path / "cal2")
    assert res.returncode == 1 and res.stderr.count("\n") == 1 and "Traceback" not in res.stderr


# --------------------------------------------------------------- rig files
def _rig_text(tmp_path, text, encoding="utf-8"):
    path = tmp_path / "r.yaml"
    path.write_bytes(text.encode(encoding) if isinstance(text, str) else text)
    return path


def test_rig_files_that_are_not_utf8_yaml_are_one_line(tmp_path):
    base = (RIGS / "paper-config3.yaml").read_text()
    path = _rig_text(tmp_path, base.replace("description:", "# caf\u00e9\ndescription:"), "latin-1")
    line = base[:base.index("description:")].count("\n") + 1
    with pytest.raises(RigError) as info:
        rigs.load(path)
    assert str(info.value) == f"{path}: not UTF-8 text (byte 0xe9 at line {line}): save the rig file as UTF-8"
    path = _rig_text(tmp_path, b"\x00\x01\x02 ELF")
    with pytest.raises(RigError, match=r"r.yaml: a binary file, not a rig file \(YAML text\)$"):
        rigs.load(path)
    res = _cli("check", _rig_text(tmp_path, np.random.default_rng(1).bytes(300)))
    assert res.returncode == 1 and res.stderr.count("\n") == 1 and "Traceback" not in res.stderr


def test_a_key_given_twice_is_refused_with_its_line(tmp_path):
    base = (RIGS / "paper-config3.yaml").read_text()
    path = _rig_text(tmp_path, base + "control:\n  taps: 8\n")
    first = base[:base.index("\ncontrol:")].count("\n") + 2
    last = base.count("\n") + 1
    with pytest.raises(RigError) as info:
        rigs.load(path)
    assert str(info.value) == (f"{path}: not valid YAML at line {last}: key 'control' given twice "
                               f"(first at line {first})")


def test_numbers_with_an_exponent_are_numbers(tmp_path):
    base = (RIGS / "paper-config3.yaml").read_text()
    assert "rate_hz: 1200" in base
    r = rigs.load(_rig_text(tmp_path, base.replace("rate_hz: 1200", "rate_hz: 1.2e3")))
    assert r.control.rate_hz == 1200.0
    assert rigs.load(_rig_text(tmp_path, base.replace("rate_hz: 1200", "rate_hz: 12e2"))).control.rate_hz == 1200.0


def test_check_refuses_what_a_later_command_would(tmp_path):
    data = yaml.safe_load((RIGS / "paper-config3.yaml").read_text())
    data["scene"]["latency_s"] = 0.001
    path = tmp_path / "x.yaml"
    path.write_text(yaml.safe_dump(data))
    res = _cli("check", path)
    assert res.returncode == 1
    assert res.stderr == (f"anc-audio: error: {path}: scene.latency_s: 1 ms is below the simulator's resampling "
                          "delay of 2.46 ms\n")
    data["scene"]["latency_s"] = 0.003
    del data["channels"]["primary"], data["channels"]["reference"]
    path.write_text(yaml.safe_dump(data))
    res = _cli("check", path)
    assert res.returncode == 1 and res.stderr == (
        f"anc-audio: error: {path}: channels: no primary output and no reference input: the controller needs the "
        "primary's electric drive as its reference (channels.primary or channels.reference), or "
        "control.reference: internal (the tone tracked from the inner mics)\n")


@pytest.mark.parametrize("where", ["before", "after"])
def test_debug_works_before_or_after_the_subcommand(tmp_path, where):
    path = tmp_path / "bad.yaml"
    path.write_text("name: x\n")
    args = ["--debug", "check", path] if where == "before" else ["check", path, "--debug"]
    res = _cli(*args)
    assert res.returncode == 1 and "Traceback" in res.stderr and "RigError" in res.stderr
    for sub in ("scene", "study", "calibrate", "identify", "run", "demo", "bench", "devices", "sim-jack"):
        assert "--debug" in _cli(sub, "--help").stdout, sub


# ------------------------------------------------------ loudspeakers and hangs
@pytest.mark.parametrize("signame, code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_fades_the_loudspeakers_out_then_closes(calibrated, sphere_file, tmp_path, signame, code):
    """`anc-audio run` (paced) interrupted during adaptation: every output fades to zero while the stream
    runs, the log ends with silent "stopped" rows, and the summary and JSON are written."""
    rig, backend, cal = calibrated
    proc = subprocess.Popen([sys.executable, "-m", "anc_audio", "run", str(sphere_file), "--calibration",
                             str(tmp_path / "cal"), "--duration", "60", "--before", "2", "--no-display", "--out",
                             str(tmp_path / "runs"), "--json", str(tmp_path / "run.json")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = proc.stderr.readline()  # the stream runs
    assert "Ctrl+C fades the loudspeakers out and stops" in first, first + proc.stderr.read()
    time.sleep(7.0)  # 2 s without control, then adaptation
    proc.send_signal(getattr(signal, signame))
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == code, err
    assert f"anc-audio: {signame} at " in err and "Traceback" not in err
    s = json.loads((tmp_path / "run.json").read_text())
    assert s["stopped_by"]["signal"] == signame and s["state"] == "stopped"
    assert s["audio_seconds"] < 20
    log = np.genfromtxt(s["log"], delimiter=",", names=True)
    mode, peak, t = log["mode"], log["peak"], log["time_s"]
    assert np.all(mode[-3:] == kernels.STOPPED) and np.all(peak[-3:] == 0.0)
    stop = int(np.flatnonzero(mode == kernels.STOPPED)[0])
    assert peak[stop - 1] > 0  # it was playing when the signal came
    silent = stop + int(np.flatnonzero(peak[stop:] == 0.0)[0])
    # the 50 ms fade, then the interpolation filter's tail, to within a block of the log
    tail_s = len(control_lowpass(48000, 1200)) / 48000
    assert t[silent] - t[stop] <= FADE_S + tail_s + 256 / 48000
    assert np.all(peak[silent:] == 0.0) and np.all(peak[stop:silent] <= peak[stop - 1] * 1.01)
    assert s["reduction_db"]["measured_mean"] > 3  # evaluated on the last seconds before the signal


def test_ctrl_c_during_a_take_fades_the_sweep_out_then_ends_the_take(make_rig, scene_cache):
    """A calibration take interrupted mid-sweep: the loudspeakers go to zero over the 50 ms fade while the
    stream still runs (a sweep cut mid-cycle is a click), then the take ends with Interrupted."""
    import threading

    from anc_audio.backends import playrec
    from anc_audio.signals import Interrupted
    from anc_audio.dsp import FADE_S

    rig = make_rig(**FAST)
    backend = open_backend(rig, cache_dir=scene_cache, paced=True)
    sim = backend.simulator
    real, played = sim.process, []

    def watch(dac):
        if not played:  # Ctrl+C 1 s after the stream's first block (not after the call: opening takes a while)
            threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGINT)).start()
        played.append(dac[:, 0].copy())
        return real(dac)

    sim.process = watch
    t = np.arange(4 * 48000) / 48000
    drive = np.zeros((len(t), backend.outputs), np.float32)
    drive[:, 0] = 0.5 * np.sin(2 * np.pi * 280 * t)
    with pytest.raises(Interrupted) as info:
        playrec(backend, drive)
    assert info.value.signum == signal.SIGINT
    out = np.concatenate(played)
    assert 0.8 * 48000 < len(out) < 1.5 * 48000  # it stopped soon after the signal, not at the end of 4 s
    blocks = [b for b in range(len(out) // 256)
              if not np.allclose(out[b * 256:(b + 1) * 256], drive[b * 256:(b + 1) * 256, 0], atol=1e-6)]
    start = 256 * blocks[0]  # the fade begins with a block
    end = start + int(FADE_S * 48000)
    assert np.all(out[end:] == 0.0) and len(out) - end >= 256  # silent, and a silent block was played
    ramp = np.linspace(1, 0, end - start, endpoint=False)
    assert np.allclose(out[start:end], drive[start:end, 0] * ramp, atol=1e-6)


def test_ctrl_c_before_control_still_writes_the_log_and_the_figure(make_rig, scene_cache, tmp_path):
    """Interrupted before control ran long enough to evaluate: nothing to reduce, but the records hold."""
    import threading

    from anc_audio import monitor

    rig = make_rig(**FAST)
    backend = open_backend(rig, cache_dir=scene_cache)
    cal = calibrate(rig, backend, tmp_path / "cal", figures=False, say=lambda line: None)
    backend.paced = True
    threading.Timer(1.5, os.kill, (os.getpid(), signal.SIGINT)).start()
    res = monitor.run(rig, backend, cal, duration_s=20.0, before_s=3.0, display=False, out_dir=tmp_path / "run")
    assert res.exit_code == 130 and res.summary["reduction_db"] == {} and res.summary["state"] == "stopped"
    assert Path(res.summary["log"]).is_file() and Path(res.summary["figure"]).is_file()


def test_figures_do_not_switch_the_matplotlib_backend(calibrated, tmp_path):
    """Drawn with the object API: a notebook's or an application's backend stays what it was."""
    import matplotlib

    from anc_audio.figures import calibration_figures

    rig, backend, cal = calibrated
    before = matplotlib.get_backend()
    matplotlib.use("svg", force=True)
    try:
        calibration_figures(cal, tmp_path)
        assert matplotlib.get_backend() == "svg"
    finally:
        matplotlib.use(before, force=True)
    assert (tmp_path / "lambda.png").read_bytes()[:4] == b"\x89PNG"


class _FakeStream:
    def __init__(self):
        self.callbacks = 0
        self.stalled = False


def test_a_stream_whose_callbacks_stop_is_reported_within_the_stall_time():
    import threading

    stream, done = _FakeStream(), threading.Event()
    dog = Watchdog(stream, stall_s=0.3)
    t0 = time.monotonic()
    for _ in range(3):
        stream.callbacks += 1
        assert dog.wait(done, 0.05) is False
    with pytest.raises(DeviceError, match=r"^the device stopped answering: no audio callback for 0\.[34] s after 3 "
                                          r"blocks"):
        while not dog.wait(done, 0.05):
            pass
    assert stream.stalled and time.monotonic() - t0 < 1.0
