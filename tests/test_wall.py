"""A wall as the scatterer (issue 31, part 1): the rigid wall's image is the half-space's exact field, the lined
wall's reflection meets its impedance condition for plane waves and is reciprocal for point sources, and a rig
with a wall is read, checked and refused in one line."""

import numpy as np
import pytest

from anc_audio import report
from anc_audio.acoustics import scene, wall
from anc_audio.acoustics.sources import Source, incident
from anc_audio.errors import RigError

C = 343.0
NORMAL = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
RIGID = wall.Wall((0.2, -0.1, 0.3), tuple(NORMAL))
LINED = wall.Wall(RIGID.point, RIGID.normal, wall.Absorber(12000.0, 0.08))


def _on_wall(w, n=6, seed=0):
    """Points of the wall's plane near its point."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(-1, 1, (n, 3))
    return w.mirror(p) + (p - w.mirror(p)) / 2  # the feet of the points on the plane


def _dn(field, points, w, h=1e-6):
    """Normal derivative (towards the room) of `field` at `points`, by central differences."""
    n = np.asarray(w.normal)
    return (field(points + h * n) - field(points - h * n)) / (2 * h)


def _sources(w):
    return (Source("point", tuple(np.asarray(w.point) + 0.8 * np.asarray(w.normal) + [0.3, -0.4, 0.2])),
            Source("plane_wave", tuple((np.asarray(w.normal) + [0.4, -0.3, 0.1]) / np.linalg.norm(
                np.asarray(w.normal) + [0.4, -0.3, 0.1]))))


def test_the_rigid_walls_reflection_is_the_sources_image_and_its_surface_is_rigid():
    k = 2 * np.pi * 150.0 / C
    sources = _sources(RIGID)
    pts = _on_wall(RIGID)
    total = lambda x: incident(x, sources, k) + wall.reflected(x, sources, k, RIGID, C)  # noqa: E731
    assert np.abs(_dn(total, pts, RIGID)).max() < 1e-6 * np.abs(_dn(lambda x: incident(x, sources, k), pts,
                                                                    RIGID)).max()
    x = np.random.default_rng(1).uniform(-2, 2, (5, 3))
    image = Source("point", tuple(RIGID.mirror(np.asarray(sources[0].position)[None])[0]))
    np.testing.assert_allclose(wall.reflected(x, sources[:1], k, RIGID, C), incident(x, [image], k), rtol=1e-12)
    np.testing.assert_allclose(total(pts), 2 * incident(pts, sources, k), rtol=1e-12)  # doubled on the wall


@pytest.mark.parametrize("f", [60.0, 120.0, 400.0])
def test_a_lined_wall_meets_its_impedance_for_plane_waves_at_every_angle(f):
    """dp/dn = j k p / z on the surface (exp(+j w t), z = Z_s / rho c, n towards the room), the reflection
    coefficient of the plane wave's own angle; a lining passive: |R| < 1, and rigid as it gets thin."""
    k = 2 * np.pi * f / C
    z = wall.surface_impedance(f, LINED.absorber, C)
    assert z.real > 0
    pts = _on_wall(LINED)
    for tilt in ([0.0, 0.0, 0.0], [0.9, -0.3, 0.2], [3.0, 1.0, -2.0]):  # normal to grazing
        u = np.asarray(LINED.normal) + tilt
        u /= np.linalg.norm(u)
        src = [Source("plane_wave", tuple(u))]
        total = lambda x: incident(x, src, k) + wall.reflected(x, src, k, LINED, C)  # noqa: E731
        lhs, rhs = _dn(total, pts, LINED), 1j * k * total(pts) / z
        assert np.abs(lhs - rhs).max() < 1e-6 * np.abs(rhs).max()
        assert abs(wall.reflection(u @ np.asarray(LINED.normal), z)) < 1
    thin = wall.surface_impedance(f, wall.Absorber(12000.0, 1e-7), C)
    assert abs(wall.reflection(1.0, thin) - 1) < 1e-3


def test_a_lined_walls_reflection_is_reciprocal():
    k = 2 * np.pi * 90.0 / C
    a, b = (np.asarray(LINED.point) + d * np.asarray(LINED.normal) + off for d, off in
            ((0.5, [0.2, 0.3, 0.0]), (1.4, [-0.6, 0.1, 0.7])))
    ab = wall.reflected(b[None], [Source("point", tuple(a))], k, LINED, C)[0, 0]
    ba = wall.reflected(a[None], [Source("point", tuple(b))], k, LINED, C)[0, 0]
    assert abs(ab - ba) < 1e-12 * abs(ab)
    rigid = wall.reflected(b[None], [Source("point", tuple(a))], k, RIGID, C)[0, 0]
    assert 0.05 < abs(ab) / abs(rigid) < 1  # the lining absorbs, some


def test_mikis_lining_at_one_frequency_by_hand():
    """Miki's formulas at f / sigma = 0.01 (100 Hz, 10 kPa s/m^2): X^-0.632 = 10^1.264 = 18.365, X^-0.618 =
    10^1.236 = 17.219."""
    zc, kc = wall.miki(100.0, 10000.0, C)
    assert zc == pytest.approx(1 + 0.0699 * 18.365 - 0.107j * 18.365, rel=1e-4)
    assert kc == pytest.approx(2 * np.pi * 100 / C * (1 + 0.109 * 17.219 - 0.160j * 17.219), rel=1e-4)


def _wall_rig(make_rig, **changes):
    base = {"scene__body": {"shape": "wall", "point": [-0.5, 0, 0], "normal": [1, 0, 0]}}
    base.update(changes)
    return make_rig(**base)


def test_a_rig_with_a_wall_scatters_by_its_image(make_rig):
    r = _wall_rig(make_rig)
    spec = scene.spec_from_rig(r)
    assert spec.solver == "wall" and r.scene.body.wall.normal == (1.0, 0.0, 0.0)
    present, removed, elements = scene.transfer_at(spec, 200.0)
    k = 2 * np.pi * 200.0 / spec.speed_of_sound
    pts = np.asarray(spec.receivers)
    np.testing.assert_allclose(removed, incident(pts, spec.sources, k), rtol=1e-12)  # removed: the free field
    np.testing.assert_allclose(present - removed, incident(r.scene.body.wall.mirror(pts), spec.sources, k),
                               rtol=1e-12)
    assert elements == 0
    lined = _wall_rig(make_rig, scene__body={"shape": "wall", "point": [-0.5, 0, 0], "normal": [2, 0, 0],
                                             "absorber": {"flow_resistivity_pa_s_m2": 20000, "thickness_m": 0.1}})
    assert lined.hash() != r.hash() and make_rig().hash() != r.hash()
    assert report.check_summary(lined)["body"]["wall"]["absorber"] == {"flow_resistivity_pa_s_m2": 20000.0,
                                                                        "thickness_m": 0.1}
    from anc_audio.figures import draw_rig

    fig, ax = draw_rig(lined)  # the wall's plane drawn where the transducers face it
    assert ax.get_xlim()[0] <= -0.5


def test_a_wall_rig_is_refused_in_one_line(make_rig, tmp_path):
    rig_file = tmp_path / "sphere-test.yaml"
    wall_body = {"shape": "wall", "point": [-0.5, 0, 0], "normal": [1, 0, 0]}
    cases = [
        ({"scene__body": dict(wall_body, point=[0.5, 0, 0])},
         "scene.inner[0]: position (0.2, -0.34641, 0) m lies behind the wall (or on it): everything is on the room's "
         "side"),
        ({"scene__body": dict(wall_body, normal=[0, 0, 0])},
         "scene.body.normal: (0, 0, 0) has no direction: give the wall's normal, towards the room"),
        ({"scene__body": {"shape": "wall", "normal": [1, 0, 0]}},
         "scene.body.point: a wall needs a point of its plane"),
        ({"scene__body": dict(wall_body, center=[0, 0, 0])},
         "scene.body.center: a wall is placed by its point and its normal"),
        ({"scene__body": dict(wall_body, absorber={"flow_resistivity_pa_s_m2": 50, "thickness_m": 0.1})},
         "scene.body.absorber.flow_resistivity_pa_s_m2: 50 Pa s/m^2 must be at least 1000 Pa s/m^2"),
        ({"scene__body": dict(wall_body, absorber={"flow_resistivity_pa_s_m2": 5000, "thickness_m": 0})},
         "scene.body.absorber.thickness_m: 0 m must be above 0 m"),
        ({"scene__body": wall_body, "scene__floor": {"z": -1.0}},
         "scene.floor: a wall and a floor together are not modelled (the room is anechoic but for the wall)"),
        ({"scene__body": wall_body, "scene__cabinets": {"size": [0.1, 0.1, 0.1]}},
         "scene.cabinets: cabinets need the BEM, and a wall is solved by its image: leave them out"),
        ({"scene__body": wall_body, "scene__solver": "bem"},
         "scene.solver: a wall is exact by its image, not by the bem: give auto"),
        ({"scene__body": dict(wall_body, point=[4.5, 0, 0], normal=[-1, 0, 0]),
          "scene__primary": {"plane_wave": {"from_azimuth_deg": 0}}},
         "scene.primary.plane_wave: the wave would come from behind the wall: it comes from the room's side "
         "(scene.body.normal (-1, 0, 0))"),
    ]
    for changes, message in cases:
        with pytest.raises(RigError) as err:
            make_rig(**changes)
        assert str(err.value) == f"{rig_file}: {message}", changes


def test_the_study_of_a_wall_looks_only_into_its_room(make_rig, tmp_path):
    """Its far field, planes and refined directions keep to the wall's room side (behind the plane the reflected
    field means nothing), as they keep above a floor."""
    from anc_audio import study

    r = make_rig(scene__body={"shape": "wall", "point": [-0.5, 0, 0], "normal": [1, 0, 0]},
                 scene__inner={"lattice": {"size": [0, 0.9, 0.6], "counts": [1, 3, 2], "center": [-0.4, 0, 0]}},
                 channels__inner=["1-6"], scene__actuators={"lattice": {"size": [0, 1.2, 0.6], "counts": [1, 4, 2],
                                                                       "center": [0.0, 0, 0]}},
                 channels__actuators=["1-8"], channels__primary=9, channels__outer=["7-9"], channels__reference=10)
    res = study.run_case(study.Case(r, 280.0))
    _, _, dirs = study.far_field_directions(study.GRID_STEP_DEG)
    R = res["farfield_radius_m"]
    in_room = (dirs * R - [-0.5, 0, 0]) @ [1, 0, 0] >= 0
    assert len(res["field"]["sphere"]["before_pa"]) == in_room.sum() < len(dirs)
    assert np.array_equal(res["grid_deg"]["in_room"].ravel(), in_room)
    assert np.isfinite(res["reduction_db"]["farfield_min"]) and res["reduction_db"]["error_sensors_mean"] > 3
    from anc_audio.figures import study_figure

    assert study_figure(res, tmp_path / "study.png").stat().st_size > 0  # its sphere drawn on the room's side


def test_a_lined_walls_long_reflection_is_simulated_whole(make_rig, scene_cache):
    """A lining's reflection rings (its phase is about constant over the band, as a half-order integrator's) and
    a far primary's image arrives long after its direct sound: the simulator's paths grow until they hold them.
    Its transfers against the scene's, loudspeakers, gains and latency aside: within 1.5 % (30 ms paths: 8 %)."""
    from anc_audio.backends import open_backend
    from anc_audio.backends.sim_paths import PATH_S, loudspeaker_response

    r = make_rig(scene__body={"shape": "wall", "point": [-0.5, 0, 0], "normal": [1, 0, 0],
                              "absorber": {"flow_resistivity_pa_s_m2": 3000, "thickness_m": 0.9}},
                 scene__primary={"point": [5.0, 0.5, 0.0], "level_pa": 1.0}, scene__band_hz=[30, 300],
                 scene__frequency_step_hz=5, scene__latency_s=0.006, control__frequency_hz=80,
                 calibration={"band_hz": [40, 250]})
    sim = open_backend(r, cache_dir=scene_cache).simulator
    assert sim.paths.actuator_length > 1.5 * PATH_S * sim.internal_rate_hz
    tr, sc, A = sim.scene_transfer, r.scene, 3
    qdot = sc.loudspeaker_pa_at_1m * 4 * np.pi / sc.density
    scale = np.r_[qdot * sim.loudspeaker_gain[:A], sim.loudspeaker_gain[A] / 0.5]  # (the primary: PRIMARY_DRIVE)
    for f0 in (60.0, 80.0, 120.0):
        j = int(np.argmin(np.abs(tr.frequencies - f0)))
        chain = (scale * sim.mic_scale[:, None] * loudspeaker_response([f0], sc.loudspeaker_band_hz)[0]
                 * np.exp(-2j * np.pi * f0 * sim.latency_samples / r.device.samplerate_hz))
        got = sim.transfer([f0], present=True)[0] - sim.transfer([f0], present=False)[0]
        want = (tr.present[j] - tr.removed[j]) * chain
        assert np.linalg.norm(got - want) < 0.015 * np.linalg.norm(want), f0
