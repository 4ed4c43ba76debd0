"""The sound-card backend: PortAudio missing, devices listed, bad settings refused with one line."""

import builtins
import json

import pytest

from anc_audio import cli, rig
from anc_audio.backends import soundcard
from anc_audio.errors import DeviceError


def soundcard_rig(tmp_path, **device):
    rate = device.get("samplerate_hz", 48000)
    d = {"name": "card", "backend": "soundcard", "control": {"rate_hz": rate / 40, "frequency_hz": 280},
         "device": {"name": "system", "inputs": 2, "outputs": 2, "samplerate_hz": 48000, "blocksize": 256,
                    **device},
         "channels": {"inner": [1], "outer": [2], "actuators": [1], "primary": 2}}
    return rig.from_dict(d, str(tmp_path / "card.yaml"))


def test_missing_portaudio_names_the_package_to_install(monkeypatch):
    real_import = builtins.__import__

    def no_portaudio(name, *args, **kwargs):
        if name == "sounddevice":
            raise OSError("PortAudio library not found")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_portaudio)
    with pytest.raises(DeviceError, match=r"^PortAudio is not installed: install the system package libportaudio2"):
        soundcard.sounddevice()


@pytest.mark.jack
def test_devices_lists_channels_and_rates(jack_server, tmp_path, capsys):
    out = tmp_path / "devices.json"
    assert cli.main(["devices", "--json", str(out)]) == 0
    devices = json.loads(out.read_text())["devices"]
    system = next(d for d in devices if d["name"] == "system")
    assert system["hostapi"] == "JACK Audio Connection Kit" and system["default_samplerate_hz"] == 48000
    assert system["inputs"] >= 1 and system["outputs"] >= 1
    assert "system" in capsys.readouterr().out


@pytest.mark.jack
def test_an_unknown_device_lists_the_devices_there_are(jack_server, tmp_path):
    with pytest.raises(DeviceError, match=r"^device.name: no input device matches 'nope' \(devices: 0 'system' "):
        soundcard.SoundcardBackend(soundcard_rig(tmp_path, name="nope"))


@pytest.mark.jack
def test_too_many_channels_are_refused(jack_server, tmp_path):
    r = soundcard_rig(tmp_path, inputs=64)
    with pytest.raises(DeviceError, match=r"^device.inputs: device 'system' has \d+ input channels, the rig opens 64$"):
        soundcard.SoundcardBackend(r)


@pytest.mark.jack
def test_an_unsupported_rate_is_refused(jack_server, tmp_path):
    with pytest.raises(DeviceError, match=r"^device.samplerate_hz: device 'system' refuses 2 input channels at "
                                          r"44100 Hz \(.*its default rate is 48000 Hz\)$"):
        soundcard.SoundcardBackend(soundcard_rig(tmp_path, samplerate_hz=44100))
