"""Every whole command the documentation shows is run: here, by a named test elsewhere, or (the validation's
measurements, minutes to hours each) named as a measurement with the page that reports it. A command added
to a page and to none of these fails the first test; the build checks every command against the parser."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from anc_audio import cli

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "docs" / "_ext"))

import anc_docs  # noqa: E402

RUN_HERE = {"anc-audio --help", "anc-audio --version", "anc-audio check paper-config3", "anc-audio demo"}
BENCH = "tests/test_bench.py::test_every_timed_block_adapts_or_the_bench_fails_loudly"
JACK_RUN = "tests/test_jack.py::test_a_run_through_sounddevice_reduces_as_much_as_on_the_loopback"
RIG_NEW = "tests/test_rig_new.py::test_rig_new_for_the_jack_simulators_sound_card"
RUN_BY = {  # the command as a page shows it -> the test that runs it (on the simulator, or through sim-jack)
    "anc-audio scene paper-config3":
        "tests/test_install.py::test_a_plain_install_finds_its_rigs_and_the_shipped_scene_from_another_folder",
    "anc-audio study paper-config3": "tests/test_study.py::test_study_command_writes_json_and_figures",
    "anc-audio calibrate paper-config3": "tests/test_calibration.py::test_paper_config3_with_its_default_noise",
    "anc-audio bench": BENCH,
    "anc-audio bench --json bench.json": BENCH,
    "anc-audio bench --block 256 --no-simulator": BENCH,
    "anc-audio devices": "tests/test_soundcard.py::test_devices_lists_channels_and_rates",
    "anc-audio sim-jack paper-config3":
        "tests/test_jack.py::test_takes_through_sounddevice_match_the_loopback_simulator",
    # the tutorial, with sim-jack's paper-config3 as the interface
    "anc-audio rig new lab.yaml --device anc-sim --inner 1-18 --outer 19-34 --actuators 1-14 --primary 15 "
    "--reference 35 --frequency 280": RIG_NEW,
    "anc-audio check lab.yaml": RIG_NEW,
    "anc-audio probe lab.yaml":
        "tests/test_jack.py::test_probe_through_jack_names_the_cables_swapped_against_the_rig_file",
    "anc-audio calibrate lab.yaml": JACK_RUN,
    "anc-audio run lab.yaml": JACK_RUN,
    "anc-audio study lab.yaml": "tests/test_study.py::test_study_command_writes_json_and_figures",
}
MEASURED = {  # a validation figure's provenance: run for the page that reports it (BEM, minutes to hours)
    "anc-audio study paper-config1 --inner-subset 28": "docs/validation.md",
    "anc-audio study paper-config2 paper-config3": "docs/validation.md",
    "anc-audio scene paper-lab": "docs/design.md",  # the floor's even part's time
    "anc-audio scene hull-model": "docs/rig-files.md",  # the bundled mesh body's figures
    "anc-audio study hull-model": "docs/rig-files.md",
    "anc-audio calibrate hull-model": "docs/rig-files.md",
    "anc-audio run hull-model": "docs/rig-files.md",
    "anc-audio calibrate active-wall": "docs/validation.md",  # the active wall's table (benchmarks/active_wall.py)
    "anc-audio run active-wall": "docs/validation.md",
    "anc-audio run paper-config3-harmonics --json run.json": "docs/design.md",  # several tones' settling
    "anc-audio run active-wall-broadband --json run.json": "docs/validation.md",  # the prediction's callback
    "anc-audio bench --blocks 64,128,256,512,1280 --no-simulator --figure blocks.png": "docs/commands/bench.md",
}


def shown():
    """Every whole command (no placeholders) a page shows, as one line."""
    pages = [p for p in (ROOT / "docs").rglob("*.md") if "_build" not in p.parts] + [ROOT / "README.md"]
    out = set()
    for page in pages:
        for _, command in anc_docs.commands(page.read_text()):
            command = " ".join(command.split())
            if not anc_docs.PLACEHOLDER.search(command) and not _mention(command):
                out.add(command)
    return out


def _mention(command):
    """`anc-audio export` in a sentence: a command named, short of its required arguments (the build checks
    that it and its options exist)."""
    return anc_docs.problem(command) is None and anc_docs._parses(cli.build_parser(), command.split()[1:],
                                                                  command) is not None


def test_every_whole_command_shown_is_run_somewhere():
    commands = shown()
    assert len(commands) >= 15
    unrun = sorted(commands - RUN_HERE - set(RUN_BY) - set(MEASURED))
    assert unrun == [], "shown in the docs and run by no test: " + "; ".join(unrun)
    for command, where in RUN_BY.items():
        path, name = where.split("::")
        assert re.search(rf"^def {name}\(", (ROOT / path).read_text(), re.M), f"{command}: no test {where}"
    for command, page in MEASURED.items():
        assert command in " ".join((ROOT / page).read_text().split()), f"{command}: not in {page}"


def test_help_and_version(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0 and re.fullmatch(r"anc-audio \d+\.\d+\.\d+\S*\n", capsys.readouterr().out)
    with pytest.raises(SystemExit) as exc:
        cli.main(["--help"])
    assert exc.value.code == 0 and "demo" in capsys.readouterr().out


def test_check_paper_config3(capsys):
    assert cli.main(["check", "paper-config3"]) == 0
    assert "paper-config3" in capsys.readouterr().out


@pytest.mark.slow
def test_the_demo_as_the_readme_runs_it(tmp_path):
    """`anc-audio demo` from an empty folder: it calibrates paper-config3 on the simulator and runs it. Here at
    the CPU's pace (--fast) and without the live table (--no-display); the README says about 20 dB."""
    out = tmp_path / "demo.json"
    res = subprocess.run([sys.executable, "-m", "anc_audio", "demo", "--fast", "--no-display", "--json", str(out)],
                         cwd=tmp_path, capture_output=True, text=True, timeout=900,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert res.returncode == 0, res.stderr[-2000:]
    summary = json.loads(out.read_text())
    assert summary["name"] == "paper-config3" and summary["state"] == "adapting"
    assert 18.0 < summary["reduction_db"]["measured_mean"] < 22.0
    assert (tmp_path / "calibrate" / "paper-config3" / "calibration.yaml").is_file()
