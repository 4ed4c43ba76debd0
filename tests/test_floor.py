"""A rigid floor, exact by the image method (issue 30, part 1): against the free field, the pressure doubling
on the floor, reciprocity, and a body resting on the floor against the body with its image in free field."""

import copy

import numpy as np
import pytest

from anc_audio import rig as rigs
from anc_audio.acoustics import scene
from anc_audio.acoustics.scene import SceneSpec
from anc_audio.acoustics.sources import Source, incident
from anc_audio.errors import RigError
from anc_audio.geometry import Body, Floor

C = 343.0
FLOOR = Floor(-0.7)


def _spec(body, sources, receivers, floor=FLOOR, solver=None):
    return SceneSpec(body, solver or ("free" if body.shape == "none" else "bem"), tuple(sources),
                     tuple(map(tuple, receivers)), C, floor=floor)


def test_without_a_body_every_transfer_is_the_free_fields_times_the_images_factor():
    rng = np.random.default_rng(3)
    src = rng.uniform([-2, -2, -0.6], [2, 2, 1.5], (4, 3))
    rec = rng.uniform([-3, -3, -0.6], [3, 3, 2.0], (7, 3))
    sources = [Source("point", tuple(p), 1.204) for p in src]
    f = 230.0
    k = 2 * np.pi * f / C
    present, removed, elements = scene.transfer_at(_spec(Body(), sources, rec), f)
    r = np.linalg.norm(rec[:, None] - src[None], axis=-1)
    image = src.copy()
    image[:, 2] = 2 * FLOOR.z - image[:, 2]
    r_img = np.linalg.norm(rec[:, None] - image[None], axis=-1)
    free = incident(rec, sources, k)
    np.testing.assert_allclose(removed, free * (1 + r / r_img * np.exp(-1j * k * (r_img - r))), rtol=1e-12)
    np.testing.assert_array_equal(present, removed)
    assert elements == 0


def test_a_mic_on_the_floor_hears_twice_the_free_field():
    sources = [Source("point", (0.3, -0.2, 0.8), 1.204), Source("plane_wave", (0.6, 0.0, 0.8), 1.0)]
    rec = np.array([[1.0, 2.0, FLOOR.z], [-2.5, 0.4, FLOOR.z]])
    k = 2 * np.pi * 150.0 / C
    np.testing.assert_allclose(incident(rec, sources, k, FLOOR), 2 * incident(rec, sources, k), rtol=1e-12)


def test_a_plane_wave_over_the_floor_is_itself_and_its_reflection():
    u = np.array([np.cos(0.4), 0.0, np.sin(0.4)])  # from 23 degrees above the horizon
    k = 2 * np.pi * 200.0 / C
    x = np.random.default_rng(0).uniform(-2, 2, (5, 3))
    u_reflected = u * [1, 1, -1]
    expected = np.exp(1j * k * x @ u) + np.exp(1j * k * (x @ u_reflected + 2 * FLOOR.z * u[2]))
    np.testing.assert_allclose(incident(x, [Source("plane_wave", tuple(u))], k, FLOOR)[:, 0], expected, rtol=1e-12)


BOX = Body("box", (0.4, 0.3, 0.25), (0.1, 0.0, -0.3), (20.0, 0.0, 0.0))


@pytest.mark.slow
def test_reciprocity_with_a_body_and_a_floor():
    a, b = (1.1, 0.4, -0.2), (-0.6, 0.9, 0.3)
    f = 180.0
    ab = scene.transfer_at(_spec(BOX, [Source("point", a)], [b]), f)[0][0, 0]
    ba = scene.transfer_at(_spec(BOX, [Source("point", b)], [a]), f)[0][0, 0]
    assert abs(ab - ba) / abs(ab) < 2e-3
    free = scene.transfer_at(_spec(BOX, [Source("point", a)], [b], floor=None), f)[0][0, 0]
    assert abs(ab - free) / abs(free) > 0.1  # the floor is heard


@pytest.mark.slow
def test_a_box_resting_on_the_floor_is_its_doubled_box_in_free_field_with_the_sources_images():
    """On the floor, a box and its image are one box of twice the height standing across the floor's plane:
    the same scene in free field, each source driven together with its image."""
    resting = Body("box", (0.4, 0.3, 0.25), (0.1, 0.0, FLOOR.z + 0.125), (20.0, 0.0, 0.0))
    doubled = Body("box", (0.4, 0.3, 0.5), (0.1, 0.0, FLOOR.z), (20.0, 0.0, 0.0))
    src = np.array([[1.2, 0.3, -0.1], [-0.9, -0.8, 0.4]])
    rec = np.array([[0.6, 0.5, -0.5], [-0.5, 0.3, 0.0], [0.2, -1.4, FLOOR.z + 0.05]])
    f = 200.0
    on_floor = scene.transfer_at(_spec(resting, [Source("point", tuple(p)) for p in src], rec), f)
    both = [Source("point", tuple(p)) for p in np.concatenate([src, FLOOR.mirror(src)])]
    free = scene.transfer_at(_spec(doubled, both, rec, floor=None), f)
    free_present = free[0][:, :2] + free[0][:, 2:]
    np.testing.assert_allclose(on_floor[1], free[1][:, :2] + free[1][:, 2:], rtol=1e-12)  # the incident fields
    scattered = on_floor[0] - on_floor[1]
    assert np.max(np.abs(scattered - (free_present - on_floor[1]))) < 0.01 * np.max(np.abs(scattered))


@pytest.mark.slow
def test_a_box_resting_on_the_floor_scatters_close_to_the_same_box_standing_a_little_clear():
    rest = Body("box", (0.4, 0.3, 0.25), (0.0, 0.0, FLOOR.z + 0.125))
    clear = Body("box", (0.4, 0.3, 0.25), (0.0, 0.0, FLOOR.z + 0.125 + 0.01))
    src = [Source("point", (1.2, 0.3, -0.3))]
    rec = np.array([[0.5, 0.4, -0.4], [-0.6, 0.2, -0.2], [0.0, -0.8, 0.0]])
    f = 150.0
    s_rest = np.subtract(*scene.transfer_at(_spec(rest, src, rec), f)[:2])
    s_clear = np.subtract(*scene.transfer_at(_spec(clear, src, rec), f)[:2])
    diff = np.max(np.abs(s_rest - s_clear)) / np.max(np.abs(s_rest))
    assert 1e-4 < diff < 0.15


@pytest.mark.parametrize("lift", [0.0, 0.15])
def test_the_floors_even_part_solves_the_whole_meshs_system(lift):
    """The solution over a floor is its own mirror image: the even part's system (half the unknowns, the upper
    half's test integrals) gives the whole mesh's surface pressures, both stages (a cabinet stays), and fields.
    Not to rounding: bempp-cl's singular rules follow an element's vertex order, which the image reverses, so
    the whole mesh's matrix is itself symmetric only to its quadrature (2e-5 here), far below the BEM's own
    discretisation error (about 1e-2)."""
    from anc_audio.acoustics import bem

    body = Body("box", (0.4, 0.3, 0.25), (0.1, 0.0, FLOOR.z + 0.125 + lift), (20.0, 0.0, 0.0))
    cabinet = Body("box", (0.15, 0.2, 0.14), (1.0, 0.3, FLOOR.z + 0.3))
    (vb, eb), (vc, ec) = bem.body_mesh(body, 0.07), bem.body_mesh(cabinet, 0.07)
    verts, elems, fixed = bem.with_image(np.concatenate([vb, vc]), np.concatenate([eb, ec + len(vb)]), FLOOR,
                                         fixed=np.r_[np.zeros(len(eb), bool), np.ones(len(ec), bool)])
    sources = (Source("point", (0.88, 0.25, FLOOR.z + 0.3)), Source("plane_wave", (-1.0, 0.0, 0.3)))
    points = np.array([[0.5, 0.1, FLOOR.z + 0.4], [-0.6, 0.4, FLOOR.z + 0.1], [0.0, -0.9, FLOOR.z + 0.6]])
    k = 2 * np.pi * 210.0 / C
    whole = bem.BemSolver(verts, elems, k, floor=FLOOR, fixed=fixed, symmetric=False)
    even = bem.BemSolver(verts, elems, k, floor=FLOOR, fixed=fixed)
    assert whole.mirror is None  # each dof and its image, the resting body's on the floor their own:
    assert (2 * len(even.mirror.rows) - even.space.global_dof_count > 0) == (lift == 0.0)
    for a, b in zip(whole.surface_pressures(sources), even.surface_pressures(sources)):
        fa, fb = whole.field(points, a), even.field(points, b)
        assert np.abs(a - b).max() < 3e-4 * np.abs(a).max()  # 1.1e-4 measured (the resting body)
        assert np.abs(fa - fb).max() < 3e-5 * np.abs(fa).max()  # 8.6e-6
    mirrored = even.surface_pressure(sources)
    np.testing.assert_array_equal(mirrored[even.mirror.images], mirrored[even.mirror.rows])


def _rig_with(**scene_changes):
    from conftest import SPHERE_RIG

    data = copy.deepcopy(SPHERE_RIG)
    data["scene"].update(scene_changes)
    return data


def test_a_floor_is_read_and_reported():
    from anc_audio.report import check_summary

    r = rigs.from_dict(_rig_with(floor={"z": -0.4}))
    assert r.scene.floor == Floor(-0.4)
    assert scene.spec_from_rig(r).solver == "bem"  # a sphere above a floor: no series
    assert check_summary(r)["floor"] == {"z": -0.4}
    assert check_summary(rigs.from_dict(_rig_with()))["floor"] is None
    assert r.hash() != rigs.from_dict(_rig_with()).hash()


@pytest.mark.parametrize("changes, message", [
    ({"floor": {"z": 0.0}}, "<rig>: scene.body: its lowest point (z = -0.3 m) is below the floor (scene.floor.z = "
                            "0 m): a body stands on the floor (within 1 mm) or above it"),
    ({"floor": {"z": -0.3}, "body": {"shape": "sphere", "radius": 0.3, "center": [0, 0, 0.5]},
      "inner": [[0.4, 0.0, 0.5], [0.0, 0.4, 0.5], [-0.4, 0.0, 0.5], [0.0, -0.4, -0.5]]},
     "<rig>: scene.inner[3]: position (0, -0.4, -0.5) m is below the floor (scene.floor.z = -0.3 m)"),
    ({"floor": {"z": -0.31}, "primary": {"point": [4.0, 0.5, -2.0]}},
     "<rig>: scene.primary.point: position (4, 0.5, -2) m is below the floor (scene.floor.z = -0.31 m)"),
    ({"floor": {"z": -0.31}, "primary": {"plane_wave": {"from_azimuth_deg": 0, "from_elevation_deg": -10}}},
     "<rig>: scene.primary.plane_wave.from_elevation_deg: a wave from below the horizon would come through the "
     "floor (scene.floor.z = -0.31 m)"),
    ({"floor": {"z": -0.31}, "solver": "series"},
     "<rig>: scene.solver: a body above a floor has no series solution: give bem, or auto (the BEM with the body's "
     "image)"),
    ({"floor": {"height": 1}}, "<rig>: scene.floor.height: unknown key 'height' (allowed: z)"),
    ({"floor": {"z": "low"}}, "<rig>: scene.floor.z: expected a number in m, got str 'low'"),
])
def test_a_floor_is_refused_under_anything(changes, message):
    with pytest.raises(RigError) as exc:
        rigs.from_dict(_rig_with(**changes))
    assert str(exc.value) == message


def test_a_body_within_a_millimetre_of_the_floor_rests_on_it():
    r = rigs.from_dict(_rig_with(floor={"z": -0.2995}))  # the sphere's lowest point is at -0.3: 0.5 mm under it
    assert r.scene.floor.z == -0.2995
