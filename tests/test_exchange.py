"""Measurements out (SOFA, WAV) and in (identify --from): the same FIRs after a round trip."""

import numpy as np
import pytest
import yaml

from anc_audio.calibration import identify_folder, identify_from, store
from anc_audio.calibration.exchange import export, frequency_responses, impulse_responses
from anc_audio.errors import AncError, CalibrationError


def _same_firs(a, b, rtol):
    for k in ("G", "H_i", "H_p"):
        assert np.array_equal(a.firs[k].delay, b.firs[k].delay), k
        scale = np.abs(a.firs[k].taps).max()
        assert np.abs(a.firs[k].taps - b.firs[k].taps).max() <= rtol * scale, k


def test_impulse_responses_transform_back_to_the_frfs_on_the_grid():
    rng = np.random.default_rng(3)
    f = np.arange(8, 121) * 5.0  # 40-600 Hz, every 5 Hz: DFT bins of 9600 samples at 48 kHz
    frf = rng.normal(size=(len(f), 3, 2)) + 1j * rng.normal(size=(len(f), 3, 2))
    ir = impulse_responses(f, frf, 48000)
    assert ir.shape == (9600, 3, 2) and np.isrealobj(ir)
    assert np.allclose(frequency_responses(ir, 48000, f), frf, atol=1e-12)
    # zero outside the band: no energy at 20 Hz or 1 kHz
    assert np.allclose(frequency_responses(ir, 48000, [20.0, 1000.0]), 0, atol=1e-12)


def test_a_delay_exports_as_a_band_limited_impulse_at_that_delay():
    f = np.arange(8, 121) * 5.0
    frf = np.exp(-2j * np.pi * f * 100 / 48000)[:, None]  # 100 samples late
    ir = impulse_responses(f, frf, 48000)[:, 0]
    assert int(np.argmax(ir)) == 100


def test_sofa_round_trip_gives_the_same_calibration(calibrated_sphere, tmp_path):
    rig, cal, folder = calibrated_sphere
    tf, ir = export(folder / "cal", sofa=tmp_path / "sphere.sofa")
    assert (tf.name, ir.name) == ("sphere.sofa", "sphere-ir.sofa")
    back = identify_from(tf, rig, tmp_path / "from-tf", figures=False, say=lambda line: None)
    _same_firs(cal, back, 1e-9)  # the noise floors came along: lambda auto chose the same lambdas
    assert np.allclose(back.lam_relative, cal.lam_relative)
    # the impulse responses: the FRFs again on the grid, to float precision
    back_ir = identify_from(ir, rig, tmp_path / "from-ir", lam=1e-3, figures=False, say=lambda line: None)
    ref = identify_folder_copy(folder / "cal", tmp_path / "ref", lam=1e-3)
    _same_firs(ref, back_ir, 1e-6)
    # the stored result runs: the rig matches it, and it was measured through "not known"
    loaded = store.load(tmp_path / "from-tf", rig)
    assert loaded.measured_with == {}


def identify_folder_copy(src, dst, lam):
    """The original calibration identified again with `lam`, in a copy (the session's fixture stays as it is)."""
    import shutil

    shutil.copytree(src, dst)
    return identify_folder(dst, lam=lam, figures=False, say=lambda line: None)


def test_wav_round_trip_gives_the_same_paths(calibrated_sphere, tmp_path):
    import soundfile

    rig, cal, folder = calibrated_sphere
    (out,) = export(folder / "cal", wav=tmp_path / "wav")
    mapping = yaml.safe_load((out / "map.yaml").read_text())
    assert mapping["mics"] == [1, 2, 3, 4, 5, 6, 7]
    assert mapping["stages"]["present"]["actuator 1"] == "present/actuator-01.wav"
    data, rate = soundfile.read(out / "removed" / "primary.wav")
    assert rate == 48000 and data.shape[1] == 7
    ref = identify_folder_copy(folder / "cal", tmp_path / "ref", lam=1e-3)
    back = identify_from(out, rig, tmp_path / "from-wav", lam=1e-3, figures=False, say=lambda line: None)
    _same_firs(ref, back, 1e-5)  # float32 WAV samples


def test_a_wav_map_with_its_columns_in_another_order(calibrated_sphere, tmp_path):
    """Another tool's files: the columns in the order the map says, not the rig's."""
    import soundfile

    rig, cal, folder = calibrated_sphere
    (out,) = export(folder / "cal", wav=tmp_path / "wav")
    order = [7, 6, 5, 4, 3, 2, 1]
    for wav in out.glob("*/*.wav"):
        data, rate = soundfile.read(wav)
        soundfile.write(wav, data[:, ::-1], rate, subtype="FLOAT")
    mapping = yaml.safe_load((out / "map.yaml").read_text())
    mapping["mics"] = order
    del mapping["written_by"]
    (out / "map.yaml").write_text(yaml.safe_dump(mapping))
    ref = identify_folder_copy(folder / "cal", tmp_path / "ref", lam=1e-3)
    back = identify_from(out, rig, tmp_path / "from-wav", lam=1e-3, figures=False, say=lambda line: None)
    _same_firs(ref, back, 1e-5)


def test_measurements_that_do_not_fit_the_rig_are_refused(calibrated_sphere, make_rig, tmp_path):
    rig, cal, folder = calibrated_sphere
    tf, _ = export(folder / "cal", sofa=tmp_path / "sphere.sofa")
    other = make_rig(channels__outer=["5-6"], channels__reference=7, device__inputs=7,
                     scene__outer={"arc": {"radius": 1.5, "count": 2, "start_deg": -50, "stop_deg": 50}})
    with pytest.raises(CalibrationError) as exc:
        identify_from(tf, other, tmp_path / "x", figures=False)
    assert str(exc.value) == f"{tf}: 7 receivers, rig sphere-test has 6 mics (inner and outer)"
    narrow = make_rig(calibration__band_hz=[40, 500])
    wide = make_rig(calibration__band_hz=[30, 500])
    export_narrow = identify_from(tf, narrow, tmp_path / "narrow", figures=False, say=lambda line: None)
    assert export_narrow.frequencies[-1] == 500  # a band inside the file's: taken from it
    with pytest.raises(CalibrationError) as exc:
        identify_from(tf, wide, tmp_path / "wide", figures=False)
    assert "frequencies 40-600 Hz do not cover the rig's calibration band 30-500 Hz" in str(exc.value)
    (tmp_path / "bad.sofa").write_bytes(b"not a sofa file")
    with pytest.raises(CalibrationError) as exc:
        identify_from(tmp_path / "bad.sofa", rig, tmp_path / "y", figures=False)
    assert str(exc.value).startswith(f"{tmp_path / 'bad.sofa'}: not a SOFA file anc-audio can read")
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_export_never_replaces_a_folder_it_did_not_write(calibrated_sphere, tmp_path):
    rig, cal, folder = calibrated_sphere
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    with pytest.raises(AncError) as exc:
        export(folder / "cal", wav=mine)
    assert str(exc.value) == (f"{mine}: exists and is not a WAV export of anc-audio (no map.yaml of ours): give a "
                              "new or empty folder")
    assert (mine / "notes.txt").read_text() == "mine"
    (out,) = export(folder / "cal", wav=tmp_path / "wav")
    export(folder / "cal", wav=out)  # its own export: replaced
    assert sorted(p.name for p in out.iterdir()) == ["map.yaml", "present", "removed"]


def test_the_commands(calibrated_sphere, tmp_path, capsys):
    import copy

    from conftest import SPHERE_RIG

    from anc_audio.cli import main

    rig, cal, folder = calibrated_sphere
    rig_file = tmp_path / "sphere-test.yaml"
    d = copy.deepcopy(SPHERE_RIG)
    d["calibration"] = {"sweep_s": 1.0, "tail_s": 0.3}
    rig_file.write_text(yaml.safe_dump(d))
    assert main(["export", str(folder / "cal"), "--sofa", str(tmp_path / "s.sofa"), "--wav", str(tmp_path / "w")]) == 0
    assert capsys.readouterr().out.splitlines() == [f"wrote {tmp_path / 's.sofa'}", f"wrote {tmp_path / 's-ir.sofa'}",
                                                    f"wrote {tmp_path / 'w'}"]
    assert main(["identify", "--from", str(tmp_path / "s.sofa"), "--rig", str(rig_file), "--out",
                 str(tmp_path / "cal"), "--json", str(tmp_path / "j.json")]) == 0
    assert store.load(tmp_path / "cal", rig).estimation_error == pytest.approx(cal.estimation_error, rel=1e-9)
    with pytest.raises(SystemExit):
        main(["identify", "--from", str(tmp_path / "s.sofa")])
    assert capsys.readouterr().err == ("anc-audio: error: identify --from FILE needs --rig RIG (and --out DIR, not a "
                                       "folder to identify again)\n")
    with pytest.raises(SystemExit):
        main(["export", str(folder / "cal")])
    assert capsys.readouterr().err == "anc-audio: error: export: give --sofa FILE, --wav DIR or both\n"


def test_export_checks_every_target_first_and_keeps_the_users_files(calibrated_sphere, tmp_path):
    rig, cal, folder = calibrated_sphere
    (out,) = export(folder / "cal", wav=tmp_path / "wav")
    (out / "notes.txt").write_text("mine")  # the user's file beside an export of ours
    with pytest.raises(AncError) as exc:
        export(folder / "cal", sofa=tmp_path / "new.sofa", wav=out)
    assert str(exc.value) == (f"{out}: an export of anc-audio with other files in it (notes.txt): give a new or "
                              "empty folder")
    assert (out / "notes.txt").read_text() == "mine" and not (tmp_path / "new.sofa").exists()
    # FILE-ir.sofa, which the user did not name, is replaced only where anc-audio wrote it
    (tmp_path / "room-ir.sofa").write_bytes(b"the user's own")
    with pytest.raises(AncError) as exc:
        export(folder / "cal", sofa=tmp_path / "room.sofa")
    assert str(exc.value) == (f"--sofa: {tmp_path / 'room-ir.sofa'} exists and is not a SOFA file of anc-audio's: "
                              "give another name")
    assert (tmp_path / "room-ir.sofa").read_bytes() == b"the user's own" and not (tmp_path / "room.sofa").exists()
    export(folder / "cal", sofa=tmp_path / "s.sofa")
    export(folder / "cal", sofa=tmp_path / "s.sofa")  # its own: replaced
    with pytest.raises(AncError) as exc:
        export(folder / "cal", sofa=tmp_path / "nowhere" / "s.sofa")
    assert str(exc.value) == f"--sofa {tmp_path / 'nowhere' / 's.sofa'}: no such folder {tmp_path / 'nowhere'}"


def test_a_wav_map_that_is_wrong_is_named_in_one_line(calibrated_sphere, tmp_path):
    rig, cal, folder = calibrated_sphere
    (out,) = export(folder / "cal", wav=tmp_path / "wav")
    mapping = yaml.safe_load((out / "map.yaml").read_text())
    for bad, message in [
        ("just text", f"{out / 'map.yaml'}: is not a mapping of keys (mics, stages: see docs/commands/identify.md)"),
        ({**mapping, "mics": [1, 2, 3, 4, 5, 6, "seven"]}, f"{out / 'map.yaml'}: mics: [1, 2, 3, 4, 5, 6, 'seven'] "
                                                         "must list the rig's 7 mic inputs (1, 2, 3, 4, 5, 6, 7) in "
                                                         "the files' column order"),
    ]:
        (out / "map.yaml").write_text(yaml.safe_dump(bad))
        with pytest.raises(CalibrationError) as exc:
            identify_from(out, rig, tmp_path / "x", figures=False)
        assert str(exc.value) == message
    (out / "map.yaml").write_text(yaml.safe_dump(mapping))
    (out / "present" / "primary.wav").unlink()
    with pytest.raises(CalibrationError) as exc:
        identify_from(out, rig, tmp_path / "x", figures=False)
    assert str(exc.value) == (f"{out / 'map.yaml'}: stages.present.primary: {out / 'present' / 'primary.wav'}: no "
                              "such file")
