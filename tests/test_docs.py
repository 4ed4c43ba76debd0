"""The documentation cannot drift: the rig reference is read from the reader, every command a page shows is
checked against the parser, and the site builds with warnings as errors."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from anc_audio import rig_reference

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "docs" / "_ext"))

import anc_docs  # noqa: E402


def test_every_key_the_reader_takes_has_a_meaning_and_no_meaning_names_a_key_it_refuses():
    assert rig_reference.check() == []


def test_a_key_the_reader_takes_without_a_meaning_is_named():
    keys = rig_reference.schema()
    keys["control.new_knob"] = {"kinds": ["number"], "unit": "Hz"}
    assert rig_reference.check(keys) == [
        "control.new_knob: the reader accepts it and MEANINGS does not say what it is for"]
    del keys["scene.seed"]
    assert "scene.seed: in MEANINGS, and the reader does not accept it" in rig_reference.check(keys)


def test_the_reference_holds_what_the_reader_checks():
    """Units, ranges, words and defaults as rig.py reads them (a few, each from a different check)."""
    keys = rig_reference.schema()
    rate = keys["device.samplerate_hz"]
    assert (rate["kinds"], rate["unit"], rate["low"], rate["high"], rate["default"]) == (
        ["whole number"], "Hz", 8000, 384000, 48000)
    assert keys["calibration.method"]["choices"] == ("sequential", "interleaved")
    assert keys["device.latency"]["kinds"] == ["choice", "number"]
    assert keys["scene.primary.plane_wave.from_elevation_deg"]["high"] == 90.0
    assert keys["arc.stop_deg"]["default"] == 360.0  # a generator's key: left out, the reader's own default
    assert keys["channels.inner"]["required"] and not keys["channels.primary"]["required"]
    assert keys["calibration.frequency_step_hz"].get("high_varies")  # its top is the band's width
    table = rig_reference.markdown()
    assert "| `device.samplerate_hz` | whole number | Hz | 8000 <= . <= 384000 | `48000` |" in table
    assert "| `control.precision` | `float64`, `float32` |  |  | `float64` |" in table


@pytest.mark.parametrize("command, message", [
    ("anc-audio run paper-config3 --fast --duration 40", None),
    ("anc-audio run RIG [--calibration DIR] [--fast]", None),
    ("anc-audio frob paper-config3", "anc-audio has no command 'frob'"),
    ("anc-audio run RIG [--quick]", "run has no option --quick"),
    ("anc-audio calibrate paper-config3 --lambda sometimes", "does not parse: anc-audio: error: calibrate: "
                                                             "argument --lambda: 'sometimes' is not"),
    ("anc-audio study paper-config9", "no bundled rig 'paper-config9'"),
    ("anc-audio check my-lab.yaml", None),
])
def test_a_shown_command_is_checked_against_the_parser(command, message):
    found = anc_docs.problem(command)
    if message is None:
        assert found is None
    else:
        assert found is not None and message in found, found


def test_commands_are_found_in_code_spans_and_shell_blocks():
    page = ("Run `anc-audio check lab.yaml` first.\n\n```sh\n$ anc-audio probe lab.yaml  # the wiring\n"
            "python3 -m venv .venv && .venv/bin/anc-audio demo\n```\n\n```text\nanc-audio not checked\n```\n")
    assert anc_docs.commands(page) == [(4, "anc-audio probe lab.yaml"), (5, "anc-audio demo"),
                                       (1, "anc-audio check lab.yaml")]


def test_the_pages_show_only_commands_the_parser_takes():
    pages = list((ROOT / "docs").rglob("*.md")) + [ROOT / "README.md"]
    shown = [(p.relative_to(ROOT), line, c) for p in pages if "_build" not in p.parts
             for line, c in anc_docs.commands(p.read_text())]
    assert len(shown) > 20
    wrong = [f"{p}:{line}: {anc_docs.problem(c)}" for p, line, c in shown if anc_docs.problem(c)]
    assert wrong == []


def test_the_readme_is_a_front_door():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 150
    assert "(docs/_static/demo-run.png)" in readme and (ROOT / "docs" / "_static" / "demo-run.png").is_file()
    for name in anc_docs_commands():
        assert f"`anc-audio {name}" in readme, f"README: no line for {name}"
    for rig in sorted(p.stem for p in (ROOT / "rigs").glob("*.yaml")):
        assert f"- `{rig}`:" in readme, f"README: no line for the bundled rig {rig}"


def anc_docs_commands():
    from anc_audio.cli import COMMANDS

    return sorted(COMMANDS)


def test_every_command_has_its_page():
    pages = {p.stem for p in (ROOT / "docs" / "commands").glob("*.md")}
    for name in anc_docs_commands():
        assert any(p == name or p.startswith(name + "-") for p in pages), f"docs/commands/: no page for {name}"


def test_the_site_builds_with_warnings_as_errors(tmp_path):
    out = tmp_path / "html"
    res = subprocess.run([str(ROOT / "docs" / "build")], capture_output=True, text=True, timeout=600,
                         env={**os.environ, "DOCS_OUT": str(out), "PYTHON": sys.executable})
    assert res.returncode == 0, res.stdout + res.stderr
    html = (out / "rig-files.html").read_text()
    assert "device.samplerate_hz" in html and "rig-reference" not in html  # the generated tables
    assert (out / "tutorial.html").is_file() and (out / "api.html").is_file()
