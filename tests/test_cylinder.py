"""A cylinder, flat or round capped (issue 32, item 2): its mesh, its distance, its rig keys, and a capsule as
long as it is wide, which is a sphere, against the sphere's series."""

import copy

import numpy as np
import pytest
from conftest import SPHERE_RIG

from anc_audio import rig as rigs
from anc_audio.acoustics import bem, sphere
from anc_audio.acoustics.sources import Source
from anc_audio.errors import RigError
from anc_audio.figures import draw_rig
from anc_audio.geometry import Body


def _closed_and_outward(v, e):
    """Every edge shared by two faces in opposite senses; the enclosed volume positive (normals outwards)."""
    edges = {}
    for t in e:
        for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            edges[(a, b)] = edges.get((a, b), 0) + 1
    assert all(n == 1 and edges.get((b, a)) == 1 for (a, b), n in edges.items())
    v0, v1, v2 = (v[e[:, i]] for i in range(3))
    cross = np.cross(v1 - v0, v2 - v0)
    assert np.all(0.5 * np.linalg.norm(cross, axis=1) > 0)  # no degenerate face
    return 0.5 * np.linalg.norm(cross, axis=1).sum(), np.einsum("ij,ij->i", v0, cross).sum() / 6


@pytest.mark.parametrize("round_caps", [False, True])
@pytest.mark.parametrize("radius, length, h", [(0.2, 1.0, 0.05), (0.3, 0.6, 0.1), (0.25, 0.5, 0.04)])
def test_the_mesh_is_closed_outward_and_has_the_cylinders_area_and_volume(radius, length, h, round_caps):
    v, e = bem.cylinder_mesh(radius, length, h, round_caps)
    area, volume = _closed_and_outward(v, e)
    body = Body("capsule" if round_caps else "cylinder", (length, 2 * radius, 2 * radius))
    straight = length - 2 * radius if round_caps else length
    exact_volume = np.pi * radius ** 2 * straight + (4 / 3 * np.pi * radius ** 3 if round_caps else 0.0)
    assert abs(area / body.area() - 1) < 0.03 and abs(volume / exact_volume - 1) < 0.05
    assert np.allclose(np.abs(body.distance(v)), 0.0, atol=0.01 * radius)  # its vertices on its surface
    assert np.max(np.abs(v[:, 0])) == pytest.approx(length / 2)


def test_the_distance_is_the_cylinders():
    flat = Body("cylinder", (1.0, 0.4, 0.4))
    capsule = Body("capsule", (1.0, 0.4, 0.4))
    p = np.array([[0.9, 0.0, 0.0], [0.0, 0.5, 0.0], [0.8, 0.0, 0.5], [0.0, 0.0, 0.0], [0.45, 0.1, 0.0]])
    np.testing.assert_allclose(flat.distance(p), [0.4, 0.3, np.hypot(0.3, 0.3), -0.2, -0.05])
    np.testing.assert_allclose(capsule.distance(p), [0.4, 0.3, np.hypot(0.5, 0.5) - 0.2, -0.2,
                                                     np.hypot(0.15, 0.1) - 0.2])


@pytest.mark.parametrize("shape", ["cylinder", "capsule"])
def test_the_lowest_point_of_a_rotated_cylinder(shape):
    body = Body(shape, (1.0, 0.4, 0.4), (0.1, 0.2, 0.3), (30.0, 20.0, 10.0))
    v, _ = bem.cylinder_mesh(0.2, 1.0, 0.01, shape == "capsule", body.center, body.rotation())
    assert v[:, 2].min() == pytest.approx(body.lowest_z(), abs=2e-4)


@pytest.mark.slow
def test_a_capsule_as_long_as_it_is_wide_scatters_as_the_sphere_series():
    a = 0.5
    k = 2.0 / a  # ka = 2
    verts, elems = bem.cylinder_mesh(a, 2 * a, 0.05, round_caps=True, rotation=Body(rotation_deg=(20.0, 35.0, 0.0))
                                     .rotation())
    rng = np.random.default_rng(5)
    d = rng.normal(size=(10, 3))
    pts = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(1.2, 3.0, (10, 1)) * a
    sources = [Source("plane_wave", (1.0, 0.0, 0.0)), Source("point", (0.3, 1.4, -0.6))]
    got = bem.BemSolver(verts, elems, k).scattered(pts, sources)
    ref = sphere.scattered(pts, sources, k, a)
    for s in range(len(sources)):
        assert np.max(np.abs(got[:, s] - ref[:, s])) <= 0.02 * np.max(np.abs(ref[:, s])), s


def _rig(body, **scene):
    data = copy.deepcopy(SPHERE_RIG)
    data["scene"]["body"] = body
    data["scene"].update(scene)
    return data


def test_a_cylinder_in_a_rig_file():
    r = rigs.from_dict(_rig({"shape": "cylinder", "radius": 0.2, "length": 0.5, "rotation_deg": [0, 0, 0]}))
    assert (r.scene.body.shape, r.scene.body.size) == ("cylinder", (0.5, 0.4, 0.4))
    r = rigs.from_dict(_rig({"shape": "cylinder", "radius": 0.2, "length": 0.5, "caps": "round"}))
    assert r.scene.body.shape == "capsule"
    fig, ax = draw_rig(r)
    assert ax.get_legend().get_texts()[0].get_text() == "body: capsule"


@pytest.mark.parametrize("body, scene, message", [
    ({"shape": "cylinder", "radius": 0.2, "length": 0.8, "size": [1, 1, 1]}, {},
     "<rig>: scene.body.size: a cylinder takes radius, length, caps, not size"),
    ({"shape": "cylinder", "radius": 0.2}, {}, "<rig>: scene.body.length: expected a number in m, got nothing"),
    ({"shape": "cylinder", "radius": 0.2, "length": 0.3, "caps": "round"}, {},
     "<rig>: scene.body.length: 0.3 m is shorter than its two round caps (2 x the radius: 0.4 m)"),
    ({"shape": "cylinder", "radius": 0.2, "length": 0.8, "caps": "domed"}, {},
     "<rig>: scene.body.caps: 'domed' is not one of: flat, round"),
    ({"shape": "sphere", "radius": 0.2, "length": 0.8}, {}, "<rig>: scene.body.length: a sphere takes radius, not "
                                                            "length"),
    ({"shape": "cylinder", "radius": 0.2, "length": 0.8}, {"inner": {"contour": {"offset": 0.1, "count": 4}}},
     "<rig>: scene.inner.contour: a contour follows a box's or a sphere's cross-section, not a cylinder's: give "
     "points, an arc or a lattice"),
])
def test_a_bad_cylinder_is_one_line(body, scene, message):
    with pytest.raises(RigError) as exc:
        rigs.from_dict(_rig(body, **scene))
    assert str(exc.value) == message
