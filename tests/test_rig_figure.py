"""`check --figure`: a picture of the arrangement, everything the rig places in it."""

import copy

import numpy as np
import pytest
from conftest import SPHERE_RIG

from anc_audio import cli, rig as rigs
from anc_audio.errors import RigError
from anc_audio.figures import draw_rig


def _legend(ax):
    return [t.get_text() for t in ax.get_legend().get_texts()]


def test_the_picture_shows_every_group_with_its_count_and_equal_axes():
    fig, ax = draw_rig(cli.load_rig("paper-config3"))
    assert _legend(ax) == ["body: box", "inner mics (18)", "outer mics (16)", "loudspeakers (14)", "primary (1)"]
    spans = [np.diff(lim)[0] for lim in (ax.get_xlim(), ax.get_ylim(), ax.get_zlim())]
    assert np.allclose(spans, spans[0])  # a metre is a metre each way
    x, y, z = ax.get_xlim(), ax.get_ylim(), ax.get_zlim()
    corners = (-0.78, 0.78)  # the 1.56 m box centred at the origin, and the primary 5 m away: all in view
    assert x[0] <= corners[0] and x[1] >= 5.0 and y[0] <= -0.47 and z[0] <= -0.25


def test_a_plane_wave_a_reference_mic_and_a_floor_are_drawn():
    data = copy.deepcopy(SPHERE_RIG)
    data["scene"].update(primary={"plane_wave": {"from_azimuth_deg": 90}}, floor={"z": -0.5},
                         reference_mic=[2.0, 1.0, 0.0])
    fig, ax = draw_rig(rigs.from_dict(data))
    assert _legend(ax) == ["body: sphere", "inner mics (4)", "outer mics (3)", "loudspeakers (3)",
                           "reference mic (1)", "plane wave from (0, 1, 0)", "floor (z = -0.5 m)"]
    assert ax.get_zlim()[0] <= -0.5


def test_the_command_writes_the_picture_and_says_so(tmp_path, capsys):
    out = tmp_path / "rig.png"
    assert cli.main(["check", "paper-config3", "--figure", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20000
    assert f"figure {out}" in capsys.readouterr().out


def test_a_rig_without_a_scene_has_no_picture(tmp_path):
    with pytest.raises(RigError) as exc:
        draw_rig(cli.load_rig("soundcard-template"))
    assert str(exc.value).endswith("soundcard-template.yaml: scene: a picture needs the positions of a scene, and "
                                   "the rig has none")


def test_the_picture_never_lands_on_the_rig_file(tmp_path, capsys):
    path = tmp_path / "r.yaml"
    path.write_text((cli.resolve_rig("paper-config3")).read_text())
    with pytest.raises(SystemExit):
        cli.main(["check", str(path), "--figure", str(path)])
    assert "--figure" in capsys.readouterr().err
    assert path.read_text() == cli.resolve_rig("paper-config3").read_text()
