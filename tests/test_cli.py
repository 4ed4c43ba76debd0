"""The command line: summaries, JSON keys, one-line errors."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from anc_audio.cli import main

RIGS = Path(__file__).resolve().parent.parent / "rigs"


def test_check_prints_and_writes_the_documented_json(tmp_path, capsys):
    out = tmp_path / "check.json"
    assert main(["check", "paper-config3", "--json", str(out)]) == 0
    assert "rig OK" in capsys.readouterr().out
    d = json.loads(out.read_text())
    for key in ("name", "backend", "frequency_hz", "speed_of_sound", "body", "positions", "hash"):
        assert key in d
    assert d["name"] == "paper-config3" and d["backend"] == "sim" and d["frequency_hz"] == 280.0
    assert d["speed_of_sound"] == pytest.approx(343.42)
    assert d["body"] == {"shape": "box", "size": [1.56, 0.94, 0.5], "center": [0.0, 0.0, 0.0],
                         "rotation_deg": [0.0, 0.0, 0.0]}
    assert [len(d["positions"][g]) for g in ("inner", "outer", "actuators")] == [18, 16, 14]
    assert d["positions"]["primary"] == {"point": [5.0, 0.0, 0.0]}


def test_check_a_plane_wave_rig_and_a_soundcard_rig(tmp_path):
    out = tmp_path / "c.json"
    main(["check", str(RIGS / "paper-config2.yaml"), "--json", str(out)])
    assert json.loads(out.read_text())["positions"]["primary"] == {"plane_wave_from": [1.0, 0.0, 0.0]}
    main(["check", "soundcard-template", "--json", str(out)])
    d = json.loads(out.read_text())
    assert d["backend"] == "soundcard" and d["body"] is None and d["positions"] is None


def _run(*args):
    return subprocess.run([sys.executable, "-m", "anc_audio", *args], capture_output=True, text=True)


def test_errors_are_one_line_with_a_non_zero_exit(tmp_path):
    data = yaml.safe_load((RIGS / "paper-config3.yaml").read_text())
    data["safety"]["output_limt"] = 0.3
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    res = _run("check", str(bad))
    assert res.returncode == 1
    assert res.stderr == (f"anc-audio: error: {bad}: safety.output_limt: unknown key 'output_limt' "
                          f"(did you mean 'output_limit'?)\n")
    res = _run("check", "no-such-rig")
    assert res.returncode == 1 and res.stderr.count("\n") == 1
    assert res.stderr.startswith("anc-audio: error: no-such-rig: no such rig file, and no bundled rig of that "
                                 "name (bundled: active-wall, active-wall-broadband, hull-model, paper-config1, ")
    res = _run("--debug", "check", str(bad))
    assert res.returncode == 1 and "Traceback" in res.stderr and "RigError" in res.stderr


def test_version():
    from importlib.metadata import version

    import anc_audio

    res = _run("--version")
    assert (res.returncode, res.stdout, res.stderr) == (0, f"anc-audio {version('anc-audio')}\n", "")
    pyproject = (Path(__file__).resolve().parent.parent / "pyproject.toml").read_text()
    assert f'\nversion = "{anc_audio.__version__}"\n' in pyproject  # the fallback is the package's version


def _help(*args):
    import os

    return subprocess.run([sys.executable, "-m", "anc_audio", *args], capture_output=True, text=True,
                          env={**os.environ, "COLUMNS": "80"})


@pytest.mark.parametrize("args", [("--help",), ()])
def test_help_lists_every_command_on_one_line_and_points_to_the_documentation(args):
    """`anc-audio --help`, and `anc-audio` alone: each command of COMMANDS with its one-line help (in an 80
    column terminal), then the epilog, whose last line points to the documentation."""
    from anc_audio.cli import COMMANDS, build_parser

    res = _help(*args)
    assert res.returncode == 0 and res.stderr == "", res.stderr
    lines = res.stdout.splitlines()
    start = lines.index("  COMMAND") + 1
    listed = lines[start:lines.index("", start)]
    assert [line.split()[0] for line in listed] == list(build_parser()._subparsers._group_actions[0].choices)
    assert sorted(line.split()[0] for line in listed) == sorted(COMMANDS)  # every command, once, on one line each
    for line in listed:
        assert line.startswith("    ") and len(line.split(None, 1)) == 2, line  # a name, then its help
    assert res.stdout.rstrip().endswith(
        "\nDocumentation: docs/index.md and the pages beside it (a site: docs/build), README.md")


def test_every_command_has_a_help_line():
    from anc_audio.cli import COMMANDS, build_parser

    sub = build_parser()._subparsers._group_actions[0]
    helps = {a.dest: a.help for a in sub._choices_actions}
    assert set(helps) == set(COMMANDS) and all(h and "\n" not in h for h in helps.values()), helps


def test_scene_builds_then_reuses_its_cache(tmp_path):
    data = yaml.safe_load((RIGS / "paper-config3.yaml").read_text())
    data["scene"]["body"] = {"shape": "sphere", "radius": 0.4}
    data["scene"]["band_hz"] = [40, 200]
    data["scene"]["latency_s"] = 0.008  # the lower internal rate's resampling filters delay 7.3 ms
    data["control"]["frequency_hz"] = 150
    path = tmp_path / "sphere.yaml"
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "scene.json"
    assert main(["scene", str(path), "--json", str(out)]) == 0
    first = json.loads(out.read_text())
    assert first["solver"] == "series" and first["frequencies"] == 25 and first["frequency_hz"] == [10.0, 250.0]
    assert not first["from_cache"] and Path(first["cache_path"]).parent == tmp_path / "cache"
    assert first["receivers"] == 34 and first["sources"] == 15
    main(["scene", str(path), "--json", str(out)])
    again = json.loads(out.read_text())
    assert again["from_cache"] and again["cache_path"] == first["cache_path"] and again["seconds"] == 0


def test_check_does_not_load_the_controllers_compiled_kernels():
    """`check` validates without the block kernel: on a fresh install (no numba cache) loading it compiles
    it, which made a first `anc-audio check` take 48 s here instead of 11."""
    code = ("import sys; from anc_audio.cli import main; main(['check', 'paper-config3']); "
            "print('kernels loaded' if 'anc_audio.control.kernels' in sys.modules else 'kernels not loaded')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.splitlines()[-1] == "kernels not loaded"
