"""`anc-audio rig new`: a commented sound-card rig file from a device's channels and rate (issue 29)."""

import json
import subprocess
import sys

import pytest
import yaml

from anc_audio import cli, rig, rig_new
from anc_audio.errors import AncError

CARD = {"index": 2, "name": "Fake Card 8x8", "hostapi": "ALSA", "inputs": 8, "outputs": 8,
        "default_samplerate_hz": 48000.0}
BIG = dict(CARD, name="Big Card", inputs=24, outputs=8)


def _write(tmp_path, device=CARD, name="lab", **channels):
    path = tmp_path / f"{name}.yaml"
    path.write_text(rig_new.rig_text(device, name, **channels))
    return rig.load(path), path.read_text()


@pytest.mark.parametrize("channels, primary, reference, source", [
    ({"inner": range(1, 9), "outer": range(9, 17), "actuators": range(1, 7)}, 7, None, "electric"),
    ({"inner": range(1, 9), "outer": range(9, 17), "actuators": range(1, 7)}, None, 17, "electric"),
    ({"inner": range(1, 9), "outer": range(9, 17), "actuators": range(1, 7)}, 7, 17, "electric"),  # a loopback
    ({"inner": (3, 1, 2, 7), "outer": (9, 10, 12), "actuators": (6, 5, 1)}, None, None, "internal"),
])
def test_the_file_loads_and_its_channels_round_trip(tmp_path, channels, primary, reference, source):
    r, text = _write(tmp_path, BIG, primary=primary, reference=reference, **channels)
    assert r.name == "lab" and r.backend == "soundcard" and r.scene is None
    assert (r.channels.inner, r.channels.outer, r.channels.actuators) == tuple(tuple(channels[g]) for g in
                                                                              ("inner", "outer", "actuators"))
    assert (r.channels.primary, r.channels.reference, r.control.source) == (primary, reference, source)
    assert (r.device.name, r.device.inputs, r.device.outputs, r.device.samplerate_hz) == ("Big Card", 24, 8, 48000)
    assert r.control.frequency_hz == 280.0 and r.control.rate_hz == 1200.0
    assert yaml.safe_load(text)["device"]["mic_sensitivity"] is None  # to decide, not made up


@pytest.mark.parametrize("device_rate, control_rate", [(48000, 1200), (96000, 1200), (192000, 1200), (44100, 1050),
                                                       (88200, 1050), (22050, 1050), (32000, 1000), (16000, 1000),
                                                       (8000, 1000), (11025, 1225)])
def test_the_control_rate_divides_the_devices_default_rate(tmp_path, device_rate, control_rate):
    r, text = _write(tmp_path, dict(CARD, default_samplerate_hz=float(device_rate)), inner=[1], outer=[2],
                     actuators=[1], primary=2)
    assert (r.device.samplerate_hz, r.control.rate_hz) == (device_rate, control_rate)
    assert f"samplerate_hz / {device_rate // control_rate} = {control_rate} Hz" in text  # the comment says why


def test_a_higher_tone_gets_a_higher_control_rate_and_a_band_around_it(tmp_path):
    r, _ = _write(tmp_path, inner=[1], outer=[2], actuators=[1], primary=2, frequency_hz=700.0)
    assert r.control.rate_hz == 2400.0 and r.control.frequency_hz == 700.0
    assert r.calibration.band_hz[0] < 700.0 < r.calibration.band_hz[1]
    with pytest.raises(AncError, match=r"^--frequency 15000 Hz: no control rate that divides the device's 48000 Hz "
                                       r"holds it \(the tone at most 0.3 x the control rate\): give a lower tone$"):
        rig_new.rig_text(CARD, "lab", inner=[1], outer=[2], actuators=[1], primary=2, frequency_hz=15000.0)


def _comment_above(text, key):
    """The comment lines right above the first line that sets `key` (a dotted path: section.key)."""
    section, _, name = key.rpartition(".")
    lines = text.splitlines()
    start = lines.index(f"{section}:") if section else 0
    i = next(n for n in range(start, len(lines)) if lines[n].lstrip().startswith(f"{name}:"))
    above = []
    while lines[i - 1].lstrip().startswith("#"):
        i -= 1
        above.insert(0, lines[i].strip())
    return above


@pytest.mark.parametrize("key, unit", [
    ("device.blocksize", "frames"), ("device.latency", "(s)"), ("device.full_scale_v", "(V"),
    ("device.mic_sensitivity", "dBFS"), ("control.rate_hz", "(Hz)"), ("control.primary_level", "full scale"),
    ("calibration.level_dbfs", "dBFS"), ("calibration.temperature_c", "degC"),
    ("safety.output_limit", "full scale"), ("safety.ramp_s", "(s)")])
def test_every_value_to_decide_is_marked_with_its_use_and_unit(key, unit):
    text = rig_new.rig_text(CARD, "lab", inner=range(1, 5), outer=range(5, 9), actuators=range(1, 7), primary=7)
    above = _comment_above(text, key)
    assert above and above[0].startswith("# DECIDE: "), (key, above)
    assert unit in " ".join(above), (key, above)


def test_the_commented_scene_loads_once_uncommented(tmp_path):
    """The scene's DECIDE block is a scene of the rig's channel counts: uncommented, `study` could read it."""
    text = rig_new.rig_text(CARD, "lab", inner=range(1, 5), outer=range(5, 9), actuators=range(1, 7), primary=7)
    assert "# DECIDE: a scene, for `anc-audio study FILE`" in text
    lines = text.splitlines()
    at = lines.index("# scene:")
    path = tmp_path / "lab.yaml"
    path.write_text("\n".join(lines[:at] + [line[2:] for line in lines[at:]]) + "\n")
    r = rig.load(path)
    assert [len(getattr(r.scene, g)) for g in ("inner", "outer", "actuators")] == [4, 4, 6]


def test_a_device_name_of_any_characters_survives_the_yaml(tmp_path):
    odd = dict(CARD, name="Odd \"card\": #1 'x' \u00e9 -")
    r, _ = _write(tmp_path, odd, inner=[1], outer=[2], actuators=[1], primary=2)
    assert r.device.name == odd["name"] and r.description.endswith("on " + odd["name"])
    r, text = _write(tmp_path, odd, inner=[1], outer=[2], actuators=[1], primary=2, device_arg="card")
    assert r.device.name == "card"
    r, text = _write(tmp_path, odd, inner=[1], outer=[2], actuators=[1], primary=2, device_arg="2")
    assert r.device.name == odd["name"]  # named by its index, which changes: the file names it by its name
    assert _comment_above(text, "device.name")[0].startswith("# DECIDE: the device, by a part of its name")


@pytest.mark.parametrize("channels, message", [
    ({"outer": [5, 6, 17]}, "--outer: channel 17 does not exist on 'Fake Card 8x8' (8 inputs, 8 outputs)"),
    ({"actuators": [1, 9]}, "--actuators: channel 9 does not exist on 'Fake Card 8x8' (8 inputs, 8 outputs)"),
    ({"primary": None, "reference": 9},
     "--reference: channel 9 does not exist on 'Fake Card 8x8' (8 inputs, 8 outputs)"),
    ({"outer": [4, 5]}, "--outer: input channel 4 is also in --inner: an input belongs to one of --inner, --outer, "
                        "--reference"),
    ({"primary": None, "reference": 2},
     "--reference: input channel 2 is also in --inner: an input belongs to one of --inner, --outer, --reference"),
    ({"primary": 6}, "--primary: output channel 6 is also in --actuators: an output belongs to one of --actuators, "
                     "--primary"),
    ({"inner": [1, 2, 1]}, "--inner: input channel 1 is given twice"),
])
def test_bad_channels_are_one_line_naming_the_option_and_the_device(channels, message):
    args = {"inner": range(1, 5), "outer": range(5, 9), "actuators": range(1, 7), "primary": 7, **channels}
    with pytest.raises(AncError) as exc:
        rig_new.rig_text(CARD, "lab", **args)
    assert str(exc.value) == message


@pytest.fixture
def fake_card(monkeypatch):
    """`rig new` sees CARD, without PortAudio."""
    asked = []

    def query(name):
        asked.append(name)
        return dict(CARD)

    monkeypatch.setattr(rig_new, "query_device", query)
    return asked


NEW = ["--device", "Fake", "--inner", "1-4", "--outer", "5-8", "--actuators", "1-4,6", "--primary", "7"]


def test_rig_new_writes_a_file_that_check_passes(tmp_path, fake_card, capsys):
    path = tmp_path / "lab.yaml"
    assert cli.main(["rig", "new", str(path), *NEW]) == 0
    out = capsys.readouterr().out
    assert out == (f"wrote {path}: rig 'lab' for 'Fake Card 8x8' (8 inputs, 8 outputs, 48000 Hz; control 280 Hz at "
                   f"1200 Hz); set the lines marked DECIDE, then: anc-audio check {path}\n")
    assert fake_card == ["Fake"]
    assert rig.load(path).channels.actuators == (1, 2, 3, 4, 6)
    assert [p.name for p in tmp_path.iterdir()] == ["lab.yaml"]  # no temporary file left
    assert cli.main(["check", str(path)]) == 0
    assert "rig OK" in capsys.readouterr().out


UNDECIDED = ["device.blocksize", "device.latency", "device.full_scale_v", "device.mic_sensitivity", "control.rate_hz",
             "control.primary_level", "calibration.level_dbfs", "calibration.temperature_c", "safety.output_limit",
             "safety.ramp_s", "scene (commented out)"]


def test_check_says_what_is_still_to_decide_until_the_marks_are_gone(tmp_path, fake_card, capsys):
    path = tmp_path / "lab.yaml"
    assert cli.main(["rig", "new", str(path), *NEW]) == 0
    out = tmp_path / "check.json"
    assert cli.main(["check", str(path), "--json", str(out)]) == 0
    assert "still to decide" in " ".join(capsys.readouterr().out.split())
    assert json.loads(out.read_text())["to_decide"] == UNDECIDED
    text = path.read_text()  # the user settles the latency: its DECIDE lines go
    lines = text.splitlines()
    i = next(n for n, line in enumerate(lines) if line.strip().startswith("latency:"))
    start = max(n for n in range(i) if "# DECIDE:" in lines[n])
    path.write_text("\n".join(lines[:start] + lines[i:]) + "\n")
    assert rig_new.undecided(path.read_text()) == [k for k in UNDECIDED if k != "device.latency"]
    assert cli.main(["check", str(path), "--json", str(out)]) == 0
    assert "device.latency" not in json.loads(out.read_text())["to_decide"]
    assert rig_new.undecided("a:\n  # DECIDE: x\n  #   more\n  b: 1\n# DECIDE: y\nc:\n  d: 2\n") == ["a.b", "c"]


def test_a_bundled_rig_has_nothing_to_decide(capsys):
    from anc_audio.report import check_summary

    assert check_summary(cli.load_rig("paper-config3"))["to_decide"] == []


def test_an_existing_file_is_refused_and_left_as_it_was(tmp_path, fake_card, capsys):
    path = tmp_path / "lab.yaml"
    path.write_text("mine\n")
    with pytest.raises(SystemExit) as exc:
        cli.main(["rig", "new", str(path), *NEW])
    assert exc.value.code == 1
    assert capsys.readouterr().err == (f"anc-audio: error: {path}: exists: rig new never writes over a file: give "
                                       "another name, or move it away\n")
    assert path.read_text() == "mine\n" and fake_card == []  # refused before any device was asked for
    # and a file that appears while the text is built: the link refuses it, the rename never replaces it
    text = rig_new.rig_text(CARD, "lab", inner=[1], outer=[2], actuators=[1], primary=2)
    with pytest.raises(AncError, match="exists: rig new never writes over a file"):
        rig_new.write(path, text)
    assert path.read_text() == "mine\n" and [p.name for p in tmp_path.iterdir()] == ["lab.yaml"]


@pytest.mark.parametrize("argv, message", [
    (["--inner", "1-x"], "rig new: argument --inner: '1-x' is not a channel list like 1-8 or 1-4,7"),
    (["--outer", "0-3"], "rig new: argument --outer: '0-3': channel 0 does not exist: channels are numbered from 1"),
    (["--actuators", "4-1"], "rig new: argument --actuators: '4-1' is not a channel list like 1-8 or 1-4,7"),
    (["--primary", "7-8"], "rig new: argument --primary: '7-8': give one channel number"),
    (["--inner", "1-99999999"], "rig new: argument --inner: '1-99999999': channel 99999999 is beyond any "
                                "interface's (at most 4096)"),
    (["--frequency", "0"], "rig new: argument --frequency: 0 Hz must be at least 10 Hz"),
])
def test_bad_arguments_are_one_line(tmp_path, fake_card, capsys, argv, message):
    with pytest.raises(SystemExit) as exc:
        cli.main(["rig", "new", str(tmp_path / "lab.yaml"), *NEW, *argv])
    assert exc.value.code == 1 and capsys.readouterr().err == f"anc-audio: error: {message}\n"
    assert not (tmp_path / "lab.yaml").exists()


def test_a_file_name_that_is_no_rig_name_is_refused(tmp_path, fake_card, capsys):
    path = tmp_path / "my lab.yaml"
    with pytest.raises(SystemExit):
        cli.main(["rig", "new", str(path), *NEW])
    assert capsys.readouterr().err == (f"anc-audio: error: {path}: the rig's name is the file's, 'my lab': letters, "
                                       "digits and . _ - only (it names its calibration folder): give another file "
                                       "name\n")
    with pytest.raises(SystemExit):
        cli.main(["rig", "new", str(tmp_path / "no" / "lab.yaml"), *NEW])
    assert capsys.readouterr().err == (f"anc-audio: error: {tmp_path / 'no'}: no such folder for the rig file "
                                       f"{tmp_path / 'no' / 'lab.yaml'}\n")


def test_a_long_device_list_is_cut_short():
    devices = [{"index": i, "name": f"dev{i}", "inputs": 2, "outputs": 2} for i in range(12)]
    brief = rig_new._brief(devices)
    assert brief.startswith("devices: 0 'dev0' (2 in, 2 out); 1 'dev1'") and brief.endswith(
        "; 7 'dev7' (2 in, 2 out); 4 more: anc-audio devices")


# ------------------------------------------------------------------ through PortAudio, on the tests' JACK server
@pytest.fixture
def sim_card(jack_server):
    """`anc-audio sim-jack paper-config3 --no-noise` in its own process (as tests/test_jack.py starts it): a
    virtual sound card of 35 inputs and 15 outputs on the tests' own JACK server."""
    from conftest import sim_jack_client

    with sim_jack_client("anc-sim-rignew") as name:
        yield name


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "anc_audio", *map(str, args)], capture_output=True, text=True,
                          timeout=120)


@pytest.mark.jack
def test_rig_new_for_the_jack_simulators_sound_card(sim_card, tmp_path):
    """`rig new` against sim-jack's device, as PortAudio reports it, with the tutorial's channels (docs/tutorial.md:
    paper-config3's); the file loads, `check` passes, and a channel the device lacks or a device that is not
    there is one line."""
    path = tmp_path / "sim-card.yaml"
    res = _cli("rig", "new", path, "--device", sim_card, "--inner", "1-18", "--outer", "19-34", "--actuators", "1-14",
               "--primary", "15", "--reference", "35", "--frequency", "280")
    assert res.returncode == 0, res.stderr
    assert res.stdout == (f"wrote {path}: rig 'sim-card' for '{sim_card}' (35 inputs, 15 outputs, 48000 Hz; control "
                          f"280 Hz at 1200 Hz); set the lines marked DECIDE, then: anc-audio check {path}\n")
    r = rig.load(path)
    assert (r.device.name, r.device.inputs, r.device.outputs, r.device.samplerate_hz) == (sim_card, 35, 15, 48000)
    assert r.channels.inner == tuple(range(1, 19)) and (r.channels.reference, r.channels.primary) == (35, 15)
    res = _cli("check", path)
    assert res.returncode == 0 and "rig OK" in res.stdout, res.stderr
    res = _cli("rig", "new", tmp_path / "other.yaml", "--device", sim_card, "--inner", "1-18", "--outer", "19-36",
               "--actuators", "1-14", "--primary", "15")
    assert (res.returncode, res.stderr) == (1, f"anc-audio: error: --outer: channel 36 does not exist on "
                                               f"'{sim_card}' (35 inputs, 15 outputs)\n")
    res = _cli("rig", "new", tmp_path / "other.yaml", "--device", "no-such-card", "--inner", "1", "--outer", "2",
               "--actuators", "1")
    assert res.returncode == 1 and res.stderr.count("\n") == 1, res.stderr
    assert res.stderr.startswith("anc-audio: error: --device 'no-such-card': no such device (devices: ")
    assert f"'{sim_card}' (35 in, 15 out)" in res.stderr
    assert not (tmp_path / "other.yaml").exists()


def test_debug_after_rig_new_shows_the_traceback(tmp_path, fake_card):
    path = tmp_path / "lab.yaml"
    path.write_text("mine\n")
    with pytest.raises(AncError, match="exists: rig new never writes over a file"):
        cli.main(["rig", "new", str(path), *NEW, "--debug"])
