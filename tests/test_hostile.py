"""Issue 27: nothing a user types, imports or interrupts turns into lost work or a confident wrong answer.

Each case of the issue is a test here (the property-based ones are in test_hostile_properties.py): files of
the user's in a calibration folder, imports over measurements, outputs over inputs, signals during the
final writes, numbers from files and from the command line checked at the door.
"""

import copy
import json
import os
import shutil
import signal

import numpy as np
import pytest
import yaml
from conftest import SPHERE_RIG

from anc_audio import cli
from anc_audio.backends import open_backend
from anc_audio.calibration import identify_folder, identify_from, store
from anc_audio.calibration.exchange import export
from anc_audio.errors import CalibrationError


def _main(capsys, *argv):
    """cli.main in this process: (exit code, stderr)."""
    try:
        code = cli.main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


@pytest.fixture
def rig_file(tmp_path, scene_cache):
    """The calibrated fixture's rig as a file (short sweeps), its scene cache beside it."""
    d = copy.deepcopy(SPHERE_RIG)
    d["calibration"] = {"sweep_s": 1.0, "tail_s": 0.3}
    path = tmp_path / "sphere-test.yaml"
    path.write_text(yaml.safe_dump(d))
    os.symlink(scene_cache, tmp_path / "cache")
    return path


def _users_files(folder):
    (folder / "notes.txt").write_text("the user's notes")
    (folder / "photos").mkdir()
    (folder / "photos" / "a.jpg").write_bytes(b"\xff\xd8 a photo")
    os.symlink("notes.txt", folder / "link")


def _has_users_files(folder):
    return ((folder / "notes.txt").read_text() == "the user's notes"
            and (folder / "photos" / "a.jpg").read_bytes() == b"\xff\xd8 a photo"
            and os.readlink(folder / "link") == "notes.txt")


# ------------------------------------------------------------------ 1. the user's files in a calibration folder
def test_identify_keeps_the_users_files_in_the_calibration_folder(calibrated, tmp_path):
    rig, backend, cal = calibrated
    out = tmp_path / "cal"
    _users_files(out)
    identify_folder(out, figures=False, say=lambda line: None)
    assert _has_users_files(out)
    assert store.load(out, rig).estimation_error == pytest.approx(cal.estimation_error)


def test_an_import_over_an_import_keeps_the_users_files(calibrated, tmp_path):
    rig, backend, cal = calibrated
    sofa, _ = export(tmp_path / "cal", sofa=tmp_path / "s.sofa")
    identify_from(sofa, rig, tmp_path / "imp", figures=False, say=lambda line: None)
    _users_files(tmp_path / "imp")
    identify_from(sofa, rig, tmp_path / "imp", figures=False, say=lambda line: None)
    assert _has_users_files(tmp_path / "imp")


def test_leftovers_with_the_users_files_are_removed_only_where_the_folder_keeps_them(calibrated, tmp_path):
    """A write killed after it copied the user's files: its temporary folder holds copies (removed, the
    folder has them); killed between its two renames: the old folder, the only one with them, is put back."""
    rig, backend, cal = calibrated
    out = tmp_path / "cal"
    _users_files(out)
    tmp = tmp_path / ".cal.tmp-999999999-abc123"
    shutil.copytree(out, tmp, symlinks=True)
    (tmp / store.PARTIAL).write_text("being written")
    size = sum(f.stat().st_size for f in tmp.rglob("*") if f.is_file() and not f.is_symlink()) / (1 << 20)
    said = store.clean_leftovers(out)
    assert said == [f"{out}: removed {tmp.name} ({size:.0f} MB), left by an interrupted write"] and not tmp.exists()
    aside = tmp_path / ".cal.old-999999999-def456"
    os.replace(out, aside)
    assert store.clean_leftovers(out) == [f"{out}: put back the calibration that an interrupted write had moved "
                                          f"to {aside.name}"]
    assert _has_users_files(out)


def test_calibrate_over_a_calibration_keeps_the_users_files(calibrated, tmp_path):
    from anc_audio.calibration import calibrate

    rig, backend, cal = calibrated
    out = tmp_path / "cal"
    _users_files(out)
    calibrate(rig, backend, out, stage="removed", figures=False, say=lambda line: None)
    assert _has_users_files(out)


# ------------------------------------------------------------------ 2. an import over a measurement
def test_an_import_does_not_replace_a_measured_calibration_unless_out_names_it(calibrated, rig_file, tmp_path,
                                                                               capsys, monkeypatch):
    rig, backend, cal = calibrated
    sofa, _ = export(tmp_path / "cal", sofa=tmp_path / "s.sofa")
    monkeypatch.chdir(tmp_path)
    shutil.copytree(tmp_path / "cal", tmp_path / "calibrate" / rig.name)
    before = (tmp_path / "calibrate" / rig.name / "stage-present.npz").stat().st_size
    code, err = _main(capsys, "identify", "--from", sofa, "--rig", rig_file)
    assert code == 1 and err == (f"anc-audio: error: calibrate/{rig.name}: holds a calibration that anc-audio "
                                 f"measured: an import replaces it only when --out names it (--out calibrate/"
                                 f"{rig.name}), else give another --out\n")
    assert (tmp_path / "calibrate" / rig.name / "stage-present.npz").stat().st_size == before
    assert _main(capsys, "identify", "--from", sofa, "--rig", rig_file, "--out", f"calibrate/{rig.name}")[0] == 0
    assert store.read_meta(tmp_path / "calibrate" / rig.name)["measured_with"] == {}
    assert _main(capsys, "identify", "--from", sofa, "--rig", rig_file)[0] == 0  # an import over an import


# ------------------------------------------------------------------ 3. outputs over inputs
def test_no_command_writes_over_its_inputs_or_inside_a_calibration_folder(calibrated, rig_file, tmp_path, capsys):
    rig, backend, cal = calibrated
    c = tmp_path / "cal"
    kept = {p: p.read_bytes() for p in [rig_file, *c.iterdir()]}
    cases = [
        (("check", rig_file, "--json", rig_file),
         f"--json {rig_file}: is the rig file, which this command reads: give another name"),
        (("check", rig_file, "--json", c / "calibration.yaml"),
         f"--json {c / 'calibration.yaml'}: lies inside the calibration folder {c}, which this command does not "
         "write: a calibration folder holds what anc-audio measured; write it elsewhere"),
        (("identify", c, "--json", c / "calibration.yaml"),
         f"--json {c / 'calibration.yaml'}: is a file of the calibration in {c}: give another name"),
        (("export", c, "--sofa", c / "paths.npz"),
         f"--sofa {c / 'paths.npz'}: lies inside the calibration folder {c}, which this command reads: write it "
         "elsewhere"),
        (("export", c, "--wav", tmp_path / "w1", "--sofa", tmp_path / "w1" / "x.sofa"),
         f"--sofa {tmp_path / 'w1' / 'x.sofa'}: lies inside the --wav folder {tmp_path / 'w1'}, which the command "
         "replaces: write it elsewhere"),
        (("run", rig_file, "--calibration", c, "--json", c / "run.json"),
         f"--json {c / 'run.json'}: lies inside the calibration folder {c}, which this command reads: write it "
         "elsewhere"),
        (("run", rig_file, "--calibration", c, "--out", c),
         f"--out {c}: lies inside the calibration folder {c}, which this command reads: write it elsewhere"),
        (("check", rig_file, "--json", tmp_path / ".." / tmp_path.name / rig_file.name),
         f"--json {tmp_path / '..' / tmp_path.name / rig_file.name}: is the rig file, which this command reads: "
         "give another name"),
    ]
    for argv, message in cases:
        assert _main(capsys, *argv) == (1, f"anc-audio: error: {message}\n"), argv
    assert {p: p.read_bytes() for p in kept} == kept and not (tmp_path / "w1").exists()
    assert sorted(p.name for p in c.iterdir()) == sorted(p.name for p in kept if p.parent == c)


# ------------------------------------------------------------------ 4. signals during the final writes
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_a_runs_final_write_waits_until_everything_is_written(calibrated, rig_file, tmp_path, capsys,
                                                                             monkeypatch, signum):
    from anc_audio.records import Records

    rig, backend, cal = calibrated
    real = Records.finish

    def signal_then_finish(self):  # the signal lands as the log's last rows are written and it is put in place
        os.kill(os.getpid(), signum)
        return real(self)

    monkeypatch.setattr(Records, "finish", signal_then_finish)
    code, err = _main(capsys, "run", rig_file, "--calibration", tmp_path / "cal", "--fast", "--duration", 12,
                      "--no-display", "--out", tmp_path / "runs", "--json", tmp_path / "s.json")
    name = signal.Signals(signum).name
    assert code == 128 + signum and err.endswith(f"Interrupted by user ({name} held until what was being written "
                                                 "was whole)\n"), err
    summary = json.loads((tmp_path / "s.json").read_text())
    (folder,) = (tmp_path / "runs").iterdir()
    rows = (folder / "log.csv").read_text().splitlines()
    assert summary["log"] == str(folder / "log.csv") and len(rows) == 1 + round(12 * 48000 / 256)
    assert (folder / "run.png").stat().st_size > 1000 and sorted(p.name for p in folder.iterdir()) == [
        "log.csv", "run.png"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the handlers put back


def test_sigterm_during_calibrates_final_write_completes_it_and_leaves_no_temporary_folder(calibrated, tmp_path,
                                                                                          monkeypatch):
    from anc_audio.signals import Interrupted

    rig, backend, cal = calibrated
    real, sent = store._write_npz, []

    def write_then_signal(path, payload, compress=True):
        if not sent:
            sent.append(os.kill(os.getpid(), signal.SIGTERM))
        real(path, payload, compress)

    monkeypatch.setattr(store, "_write_npz", write_then_signal)
    with pytest.raises(Interrupted) as info:
        identify_folder(tmp_path / "cal", figures=False, say=lambda line: None)
    assert info.value.signum == signal.SIGTERM
    assert store.load(tmp_path / "cal", rig).estimation_error == pytest.approx(cal.estimation_error)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".cal.")] == []


# ------------------------------------------------------------------ 5-6. numbers from files
def _sofa(tmp_path, calibrated, edit, name="y.sofa", ir=False):
    import sofar

    sofa, ir_path = export(tmp_path / "cal", sofa=tmp_path / "s.sofa")
    s = sofar.read_sofa(str(ir_path if ir else sofa), verbose=False)
    edit(s)
    sofar.write_sofa(str(tmp_path / name), s)
    return tmp_path / name


def _nan_at_90_hz(s):
    i = int(np.flatnonzero(np.asarray(s.N) == 90)[0])
    s.Data_Real[1, 5, i, 0] = np.nan  # the removed stage, an outer mic, 90 Hz


def _zeros(s):
    s.Data_Real[:], s.Data_Imag[:] = 0.0, 0.0


def _n_nan(s):
    n = np.array(s.N, float)
    n[4] = np.nan
    s.N = n


def _n_twice(s):
    n = np.array(s.N, float)
    n[3] = n[2]
    s.N = n


def _inner_dead(s):
    s.Data_Real[0, 2], s.Data_Imag[0, 2] = 0.0, 0.0


def _inf_ir(s):
    s.Data_IR[0, 0, 5, 0] = np.inf


@pytest.mark.parametrize("edit, ir, message", [
    (_nan_at_90_hz, False, "stage removed: the FRF of input 6 (outer) from actuator 1 (output 1) at 90 Hz is "),
    (_zeros, False, "stage present: input 1 (inner) hears nothing (every FRF zero): is it dead or unplugged?"),
    (_inner_dead, False, "stage present: input 3 (inner) hears nothing (every FRF zero): is it dead or unplugged?"),
    (_n_nan, False, "N holds nan: frequencies are finite numbers of Hz"),
    (_n_twice, False, "N holds 50 Hz twice: each frequency once"),
    (_inf_ir, True, "Data.IR of stage present, input 1 (inner), actuator 1 (output 1), sample 5 is inf: not a "
                    "measurement"),
])
def test_a_sofa_that_is_not_a_measurement_is_one_line_and_nothing_is_written(calibrated, tmp_path, edit, ir, message):
    rig, backend, cal = calibrated
    path = _sofa(tmp_path, calibrated, edit, ir=ir)
    with pytest.raises(CalibrationError) as exc:
        identify_from(path, rig, tmp_path / "imp", figures=False)
    assert str(exc.value).startswith(f"{path}: {message}")
    assert not (tmp_path / "imp").exists()


def test_a_sofa_with_falling_frequencies_reads_as_the_same_measurement(calibrated, tmp_path):
    rig, backend, cal = calibrated

    def reverse(s):
        s.N = np.asarray(s.N)[::-1]
        for k in ("Data_Real", "Data_Imag", "NoiseFloor"):
            setattr(s, k, np.asarray(getattr(s, k))[:, :, ::-1])

    imp = identify_from(_sofa(tmp_path, calibrated, reverse), rig, tmp_path / "imp", figures=False,
                        say=lambda line: None)
    assert imp.estimation_error == pytest.approx(cal.estimation_error, rel=1e-9)


def test_a_fir_sofas_delay_is_applied(calibrated, tmp_path):
    rig, backend, cal = calibrated

    def delay(s):
        s.Data_Delay = np.full((1, s.Data_IR.shape[1], s.Data_IR.shape[3]), 100.0)

    from anc_audio.calibration.exchange import read_stages

    plain = read_stages(tmp_path / "s-ir.sofa" if (tmp_path / "s-ir.sofa").exists() else
                        export(tmp_path / "cal", sofa=tmp_path / "s.sofa")[1], rig)
    late = read_stages(_sofa(tmp_path, calibrated, delay, ir=True), rig)
    f = plain["present"].frequencies
    shift = np.exp(-2j * np.pi * f * 100 / 48000)[:, None, None]
    assert np.allclose(late["present"].frf, plain["present"].frf * shift, rtol=0, atol=1e-12)


def test_wav_imports_that_are_cut_short_or_name_what_the_rig_lacks_are_refused(calibrated, tmp_path):
    import soundfile as sf

    rig, backend, cal = calibrated
    (w,) = export(tmp_path / "cal", wav=tmp_path / "w")
    first = w / "present" / "actuator-01.wav"
    ir, rate = sf.read(first, always_2d=True)

    def refused(message):
        with pytest.raises(CalibrationError) as exc:
            identify_from(w, rig, tmp_path / "imp", figures=False)
        assert str(exc.value) == message
        assert not (tmp_path / "imp").exists()

    sf.write(w / "removed" / "actuator-01.wav", ir[: len(ir) // 3], rate, subtype="FLOAT")
    refused(f"{w / 'removed' / 'actuator-01.wav'}: 3200 frames, {first} has 9600: the impulse responses of one "
            "measurement are all as long (a file cut short?)")
    for f in w.rglob("*.wav"):  # all cut alike: too short for the calibration grid's steps
        x, _ = sf.read(f, always_2d=True)
        sf.write(f, x[:3200], rate, subtype="FLOAT")
    refused(f"{first}: impulse responses of 3200 samples at 48000 Hz: the calibration grid's 5 Hz steps need at "
            "least 9600 (0.2 s)")
    shutil.rmtree(w)
    export(tmp_path / "cal", wav=w)
    sf.write(w / "removed" / "primary.wav", np.where(np.arange(len(ir))[:, None] == 7, np.inf, ir), rate,
             subtype="FLOAT")
    refused(f"{w / 'removed' / 'primary.wav'}: sample 7 of column 1 is inf: not a measurement")
    shutil.rmtree(w)
    export(tmp_path / "cal", wav=w)
    m = yaml.safe_load((w / "map.yaml").read_text())
    m["stages"]["present"]["actuator 9"] = "present/actuator-01.wav"
    (w / "map.yaml").write_text(yaml.safe_dump(m))
    refused(f"{w / 'map.yaml'}: stages.present.actuator 9: rig sphere-test has no such source (sources: actuator "
            "1, actuator 2, actuator 3, primary)")
    del m["stages"]["present"]["actuator 9"]
    (w / "map.yaml").write_text(yaml.safe_dump(m))
    from anc_audio.calibration.exchange import read_stages

    by_map, by_folder = read_stages(w / "map.yaml", rig), read_stages(w, rig)  # the folder's map names the folder
    assert np.array_equal(by_map["removed"].frf, by_folder["removed"].frf)
    assert np.allclose(by_folder["removed"].frf, cal.stages["removed"].frf, rtol=0, atol=1e-6)


def test_stored_files_with_non_finite_numbers_are_one_line_naming_the_fix(calibrated, tmp_path):
    rig, backend, cal = calibrated
    c = tmp_path / "cal"
    z = dict(np.load(c / "paths.npz"))
    z["G:taps"] = z["G:taps"].copy()
    z["G:taps"].flat[3] = np.nan
    np.savez(c / "paths.npz", **z)
    with pytest.raises(CalibrationError) as exc:
        store.load(c, rig)
    assert str(exc.value) == (f"{c / 'paths.npz'}: G:taps holds 1 values that are not finite: anc-audio identify "
                              f"{c} rebuilds it from the stages")
    z = dict(np.load(c / "stage-present.npz"))
    z["frf"] = z["frf"] * np.nan
    np.savez(c / "stage-present.npz", **z)
    with pytest.raises(CalibrationError) as exc:
        identify_folder(c, figures=False)
    assert str(exc.value) == (f"{c / 'stage-present.npz'}: stage present: the FRF of input 1 (inner) from "
                              "actuator 1 (output 1) at 40 Hz is (nan+nanj): not a measurement: anc-audio calibrate "
                              "--stage present measures it again")


def test_identified_paths_that_are_not_finite_are_never_written(calibrated, tmp_path):
    rig, backend, cal = calibrated
    cal.firs["H_i"].taps[0, 0, 0] = np.inf
    with pytest.raises(CalibrationError) as exc:
        store.write(tmp_path / "new", cal.rig, cal.stages, cal, figures=False)
    assert str(exc.value) == f"{tmp_path / 'new'}: H_i:taps holds 1 values that are not finite: not written"
    assert not (tmp_path / "new").exists() and not list(tmp_path.glob(".new.*"))


# ------------------------------------------------------------------ 10, 13. check refuses what a later command would
@pytest.mark.parametrize("changes, message", [
    ({"control__frequency_hz": 550}, "control.frequency_hz: 550 Hz is above the controller's pass band (0.4 x the "
                                     "control rate: 480 Hz)"),
    ({"control__frequency_hz": [280, 280.0000001], "control__taps": 8},
     "control.frequency_hz: the tones 280 and 280.0000001 Hz are closer than the calibration's frequency step (5 Hz, "
     "calibration.frequency_step_hz): it cannot tell them apart"),
    ({"channels__reference": 8, "control__reference": "acoustic", "scene__reference_mic": [4.0, 0.5, 0.0]},
     "scene.reference_mic: position (4, 0.5, 0) m is 0 m from the source scene.primary.point: a mic must be at "
     "least 0.01 m from every source"),
    ({"scene__inner": [[0.8, 0.0, 0.002], [0.0, 0.4, 0.0], [0.0, -0.4, 0.0], [0.0, 0.0, 0.4]]},
     "scene.inner[0]: position (0.8, 0, 0.002) m is 0.002 m from the source scene.actuators[1]: a mic must be at "
     "least 0.01 m from every source"),  # the loudspeakers' arc: -40, 0 and 40 degrees at 0.8 m
])
def test_check_refuses_what_calibrate_would_fail_on(make_rig, changes, message):
    from anc_audio.errors import RigError

    with pytest.raises(RigError) as exc:
        make_rig(**changes)
    assert str(exc.value).split(": ", 1)[1] == message


# ------------------------------------------------------------------ 11. command-line numbers
@pytest.mark.parametrize("argv, message", [
    (("run", "R", "--step", "0"), "run: argument --step: 0 must be above 0"),
    (("run", "R", "--step", "-1"), "run: argument --step: -1 must be above 0"),
    (("run", "R", "--step", "nan"), "run: argument --step: nan is not finite"),
    (("run", "R", "--step", "inf"), "run: argument --step: inf is not finite"),
    (("run", "R", "--duration", "nan"), "run: argument --duration: nan s is not finite"),
    (("run", "R", "--duration", "1e12"), "run: argument --duration: 1e+12 s must be at most 1e+07 s"),
    (("run", "R", "--before", "nan"), "run: argument --before: nan s is not finite"),
    (("run", "R", "--after", "inf"), "run: argument --after: inf s is not finite"),
    (("identify", "C", "--lambda", "nan"), "identify: argument --lambda: nan relative to the largest singular value "
                                          "is not finite"),
    (("identify", "C", "--lambda", "inf"), "identify: argument --lambda: inf relative to the largest singular value "
                                          "is not finite"),
    (("calibrate", "R", "--lambda", "-1"), "calibrate: argument --lambda: -1 relative to the largest singular value "
                                          "must be at least 0 relative to the largest singular value"),
    (("probe", "R", "--calibrator", "94", "--calibrator-hz", "nan"),
     "probe: argument --calibrator-hz: nan Hz is not finite"),
    (("probe", "R", "--calibrator", "200"), "probe: argument --calibrator: 200 dB SPL must be at most 140 dB SPL"),
    (("study", "R", "--frequency", "-5"), "study: argument --frequency: -5 Hz must be above 0 Hz"),
    (("study", "R", "--workers", "2.5"), "study: argument --workers: '2.5' is not a whole number of workers"),
    (("bench", "--block", "0"), "bench: argument --block: 0 frames must be at least 1 frames"),
    (("bench", "--taps", "x"), "bench: argument --taps: 'x' is not a whole number of taps"),
    (("run", "R", "--frobnicate"), "unrecognized arguments: --frobnicate"),
    (("frobnicate",), "argument COMMAND: invalid choice: 'frobnicate' (choose from 'check', 'scene', 'study', "
                      "'calibrate', 'probe', 'identify', 'export', 'run', 'demo', 'bench', 'devices', 'rig', "
                      "'sim-jack')"),
])
def test_numbers_on_the_command_line_are_checked_as_rig_keys_are(capsys, argv, message):
    assert _main(capsys, *argv) == (1, f"anc-audio: error: {message}\n")


def test_a_calibrators_tone_it_cannot_hear_is_refused_before_any_take(rig_file, capsys, monkeypatch):
    from anc_audio.calibration import measure

    monkeypatch.setattr(measure.Measurement, "stage", lambda *a: pytest.fail("measured"))
    code, err = _main(capsys, "probe", rig_file, "--calibrator", 94, "--calibrator-hz", 0.1, "--yes")
    assert (code, err) == (1, "anc-audio: error: --calibrator-hz 0.1: a calibrator's tone is 20 Hz to 21600 Hz (0.9 "
                              "x the device's Nyquist frequency); 250 or 1000 Hz as a rule\n")


def test_a_step_far_past_the_stability_limit_is_refused_before_the_stream(calibrated, rig_file, tmp_path, capsys):
    code, err = _main(capsys, "run", rig_file, "--calibration", tmp_path / "cal", "--fast", "--step", "1e9",
                      "--no-display", "--out", tmp_path / "runs")
    assert code == 1 and err.startswith("anc-audio: error: step 1e+09 is ") and "x the loop's stability limit" in err
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


# ------------------------------------------------------------------ 13. smaller
def test_an_event_after_the_run_is_refused(calibrated, rig_file, tmp_path, capsys):
    (tmp_path / "ev.yaml").write_text("[{at_s: 1.0e12, event: dead_mic, channel: 1}]\n")
    code, err = _main(capsys, "run", rig_file, "--calibration", tmp_path / "cal", "--fast", "--duration", 12,
                      "--no-display", "--events", tmp_path / "ev.yaml", "--out", tmp_path / "runs")
    assert (code, err.splitlines()[-1]) == (1, "anc-audio: error: --events: the event dead_mic at 1e+12 s comes "
                                               "after the run's end (12 s): it would never happen; give a longer "
                                               "--duration or drop it")


def test_json_summaries_are_strict_json(calibrated, rig_file, tmp_path, capsys):
    """No NaN or Infinity (strict readers refuse them): null. --no-noise makes the worst path SNR infinite."""
    code, _ = _main(capsys, "calibrate", rig_file, "--out", tmp_path / "c2", "--yes", "--no-noise", "--json",
                    tmp_path / "c.json")

    def refuse(name):
        raise ValueError(f"{name} in strict JSON")

    assert code == 0
    summary = json.loads((tmp_path / "c.json").read_text(), parse_constant=refuse)
    assert summary["snr_db_min"] is None


def test_converged_after_is_null_for_a_run_that_did_not_converge(calibrated, tmp_path):
    from anc_audio import monitor

    rig, backend, cal = calibrated
    res = monitor.run(rig, backend, cal, duration_s=12.0, display=False,
                      on_block=lambda ctl, indata: indata.__setitem__((slice(None), 0), np.nan)
                      if ctl.block * ctl.block_s > 7 else None)
    assert res.summary["diverged"] and res.summary["converged_after_s"] is None


# ------------------------------------------------------------------ 7. no inner mic left
def test_every_inner_mic_dead_holds_control_and_nulls_the_estimate(calibrated):
    """It read estimated 149.1 dB, reliable, state adapting (G identified on no mic, the estimate H_i u driven
    to zero with the drives). With no inner mic there is no estimate: the loudspeakers fade, the run says why."""
    from anc_audio import monitor
    from anc_audio.backends.events import Event
    from anc_audio.control.slots import LOG_PEAK

    rig, backend, cal = calibrated
    res = monitor.run(rig, backend, cal, duration_s=16.0, display=False,
                      events=[Event(at_s=8.0, kind="dead_mic", channel=c) for c in rig.channels.inner])
    s, ctl = res.summary, res.controller
    assert s["state"] == "held" and s["reason"] == ("no inner mic works (inner 1-4 dead): nothing estimates the "
                                                    "scattered field")
    assert [h["lost"] for h in s["holds"]] == ["inner"] and s["path_changes"] == []
    red = s["reduction_db"]
    assert red["estimated_mean"] is None and not red["estimated_reliable"] and abs(red["truth_mean"]) < 0.5
    assert s["converged_after_s"] is None
    t = np.arange(ctl.block) * ctl.block_s
    assert np.all(ctl.log[:ctl.block][t > s["holds"][0]["time_s"] + 0.1, LOG_PEAK] == 0.0)


# ------------------------------------------------------------------ 12. a run of any length in bounded memory
def test_a_long_run_keeps_rings_of_its_log_and_signals_and_writes_every_block(calibrated, tmp_path):
    """A run longer than its rings (the evaluation's longer window and RING_MARGIN_S): the kernel's log and
    control-rate signals wrap, the main thread drains every block into log.csv as it goes, keeps the window
    before control out of the ring, and the evaluation, the convergence time and the callback's statistics
    read the same as a short run's. Its memory is the rings', whatever the duration (it was 13.7 GB for 24 h)."""
    from anc_audio import monitor

    rig, backend, cal = calibrated
    duration = monitor.EVAL_S + monitor.RING_MARGIN_S + 40.0  # 105 s, 40 past the rings
    res = monitor.run(rig, backend, cal, duration_s=duration, display=False, out_dir=tmp_path / "run")
    s, ctl = res.summary, res.controller
    blocks = ctl.block
    assert ctl.log.shape[0] < 0.7 * blocks and ctl.rec.shape[0] < 0.7 * duration * ctl.rate_hz  # the rings wrapped
    rows = np.loadtxt(tmp_path / "run" / "log.csv", delimiter=",", skiprows=1)
    assert len(rows) == blocks and s["log_blocks_lost"] == 0
    assert np.allclose(rows[:, 0], np.arange(blocks) * ctl.block_s, rtol=0, atol=1e-5)
    mode = monitor.LOG_FIELDS.index("mode") + 1
    assert np.all(rows[: int(4.9 / ctl.block_s), mode] == 0) and np.all(rows[-100:, mode] == 2)  # off, adapting
    red = s["reduction_db"]
    short = monitor.run(rig, open_backend(rig, cache_dir=tmp_path / "c2"), cal, duration_s=30.0, display=False).summary
    assert abs(red["truth_mean"] - short["reduction_db"]["truth_mean"]) < 1.0, (red, short["reduction_db"])
    assert abs(red["measured_mean"] - short["reduction_db"]["measured_mean"]) < 1.0
    assert 0 < s["converged_after_s"] < duration - 5 and s["callback"]["p99_ms"] <= s["callback"]["max_ms"]



# ------------------------------------------------------------------ 13. export to a full disk
def test_export_to_a_full_disk_is_one_line_and_leaves_nothing(calibrated, tmp_path, monkeypatch):
    """netCDF4 reports a full disk as "RuntimeError: NetCDF: HDF error", libsndfile as its own error: both one
    line; the first SOFA file, written, is not left without its pair; no temporary file stays. The disk's
    room is checked first (a tmpfs of 300 kB here: "0 MB free, the --sofa files ... need about 5 MB")."""
    import sofar
    import soundfile

    from anc_audio.calibration import exchange
    from anc_audio.errors import AncError

    rig, backend, cal = calibrated
    monkeypatch.setattr(exchange, "check_destination", lambda *a, **k: None)  # as if the room ran out later
    real, calls = sofar.write_sofa, []

    def second_fails(path, *a, **k):
        calls.append(path)
        if len(calls) == 2:
            raise RuntimeError("NetCDF: HDF error")
        return real(path, *a, **k)

    monkeypatch.setattr(sofar, "write_sofa", second_fails)
    (tmp_path / "out").mkdir()
    with pytest.raises(AncError) as exc:
        export(tmp_path / "cal", sofa=tmp_path / "out" / "x.sofa")
    assert str(exc.value) == f"{tmp_path / 'out' / 'x-ir.sofa'}: cannot write the SOFA file: NetCDF: HDF error"
    assert list((tmp_path / "out").iterdir()) == []

    def full(*a, **k):
        raise soundfile.LibsndfileError(0, "System error.")

    monkeypatch.setattr(soundfile, "write", full)
    with pytest.raises(AncError) as exc:
        export(tmp_path / "cal", wav=tmp_path / "out" / "w")
    assert str(exc.value).startswith(f"{tmp_path / 'out' / 'w'}: cannot write the WAV files: ")
    assert list((tmp_path / "out").iterdir()) == []


def test_a_wav_export_of_a_rig_whose_tone_is_off_the_grid_reads_back(make_rig, scene_cache, tmp_path):
    """The grid holds the tone (283 Hz between 280 and 285): its step is still 5 Hz, and the export's impulse
    responses, rate / 5 Hz long, are long enough for it (refused when the length check took the closest two
    frequencies for the step: tried)."""
    from anc_audio.calibration import calibrate

    rig = make_rig(control__frequency_hz=283, calibration__sweep_s=1.0, calibration__tail_s=0.3)
    cal = calibrate(rig, open_backend(rig, cache_dir=scene_cache), tmp_path / "cal", figures=False,
                    say=lambda line: None)
    (w,) = export(tmp_path / "cal", wav=tmp_path / "w")
    imp = identify_from(w, rig, tmp_path / "imp", figures=False, say=lambda line: None)
    on = np.abs(cal.frequencies / 5 - np.round(cal.frequencies / 5)) < 1e-9  # exact on the bins (283 Hz: between)
    assert np.allclose(imp.stages["present"].frf[on], cal.stages["present"].frf[on], rtol=0, atol=1e-6)
