"""Installed as from a wheel (`pip install .`, not editable), anc-audio finds its bundled rigs and their shipped
scene from any folder; what only some commands need is an extra, named when it is missing."""

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from anc_audio import bundled, rig
from anc_audio.acoustics import scene
from anc_audio.errors import SceneError

ROOT = Path(__file__).resolve().parent.parent


def test_the_package_list_names_every_package_and_the_rigs():
    text = (ROOT / "pyproject.toml").read_text()
    listed = ast.literal_eval(re.search(r"^packages = (\[[^\]]*\])", text, re.M).group(1))
    found = sorted("anc_audio" + ("." + ".".join(p.parent.relative_to(ROOT / "anc_audio").parts)
                                  if p.parent != ROOT / "anc_audio" else "")
                   for p in (ROOT / "anc_audio").rglob("__init__.py"))
    assert sorted(listed) == sorted(found + ["anc_audio.rigs"])
    assert '"anc_audio.rigs" = "rigs"' in text
    assert '"anc_audio.rigs" = ["*.yaml", "cache/*.npz", "meshes/*.stl"]' in text


def test_a_plain_install_finds_its_rigs_and_the_shipped_scene_from_another_folder(tmp_path):
    dist, site, elsewhere = tmp_path / "dist", tmp_path / "site", tmp_path / "elsewhere"
    elsewhere.mkdir()
    pip = [sys.executable, "-m", "pip", "-q", "--disable-pip-version-check"]
    subprocess.run(pip + ["wheel", "--no-deps", "-w", str(dist), str(ROOT)], check=True, capture_output=True)
    wheel = next(dist.glob("anc_audio-*.whl"))
    subprocess.run(pip + ["install", "--no-deps", "--target", str(site), str(wheel)], check=True,
                   capture_output=True)
    env = dict(os.environ, PYTHONPATH=str(site), XDG_CACHE_HOME=str(tmp_path / "user-cache"))
    code = ("import sys, anc_audio; print(anc_audio.__file__); from anc_audio.cli import main; "
            "sys.exit(main(sys.argv[1:]))")
    check = subprocess.run([sys.executable, "-c", code, "check", "paper-config3"], cwd=elsewhere, env=env,
                           capture_output=True, text=True)
    assert check.returncode == 0, check.stdout + check.stderr
    assert check.stdout.splitlines()[0].startswith(str(site / "anc_audio"))  # the installed copy, not this one
    assert "paper-config3" in check.stdout
    hull = subprocess.run([sys.executable, "-c", code, "check", "hull-model"], cwd=elsewhere, env=env,
                          capture_output=True, text=True)  # its mesh file is package data too
    assert hull.returncode == 0 and "rig OK" in hull.stdout, hull.stdout + hull.stderr
    sc = subprocess.run([sys.executable, "-c", code, "scene", "paper-config3"], cwd=elsewhere, env=env,
                        capture_output=True, text=True)
    assert sc.returncode == 0, sc.stdout + sc.stderr
    assert str(site / "anc_audio" / "rigs" / "cache") in sc.stdout  # read from the package's data, not computed


def test_a_rig_folder_that_cannot_be_written_caches_in_the_users_cache_and_reads_the_shipped_scene(
        tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    r = rig.load(bundled.rigs_dir() / "paper-config3.yaml")
    assert scene.default_cache_dir(r) == bundled.rigs_dir() / "cache"
    monkeypatch.setattr(bundled, "writable", lambda folder: False)
    assert scene.default_cache_dir(r) == tmp_path / "xdg" / "anc-audio"
    # any cache folder finds the shipped scene of the same physics (a copy of the rig elsewhere, a user cache)
    spec = scene.spec_from_rig(r)
    freqs = scene.frequency_grid(r.scene.band_hz, r.scene.frequency_step_hz)
    tr = scene.cached(spec, freqs, tmp_path / "empty", "my-copy")
    assert tr is not None and tr.from_cache and Path(tr.cache_path).parent == bundled.shipped_cache()
    assert np.all(np.isfinite(tr.present))


def test_a_missing_extra_is_named_in_one_line(monkeypatch):
    from anc_audio.acoustics import bem
    from anc_audio.backends import jack_sim

    monkeypatch.setitem(sys.modules, "bempp_cl", None)
    monkeypatch.setitem(sys.modules, "bempp_cl.api", None)
    with pytest.raises(SceneError, match=r"^a scene of this body needs the BEM, which is the extra 'bem': pip "
                                         r"install 'anc-audio\[bem\]' \(bempp-cl; "):
        bem._bempp()
    assert "pip install 'anc-audio[jack]'" in jack_sim.INSTALL_JACK
    from anc_audio import mesh_files
    from anc_audio.errors import RigError

    stl = bundled.rigs_dir() / "meshes" / "suboff-1to4.stl"
    monkeypatch.setitem(sys.modules, "trimesh", None)
    with pytest.raises(RigError, match=r"^" + re.escape(f"{stl}: reading a mesh needs the extra 'mesh': pip install "
                                                        f"'anc-audio[mesh]' (")):
        mesh_files.read(stl, "mm")
