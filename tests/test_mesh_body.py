"""A body read from a mesh file (issue 32): every defect of a CAD export answered in its one line, a mesh body's
geometry against the built-in shapes', and its scene against the built-in box's and the series sphere's."""

import numpy as np
import pytest

trimesh = pytest.importorskip("trimesh")

from anc_audio import mesh_files, report  # noqa: E402
from anc_audio.acoustics import bem, cabinets, scene, sphere  # noqa: E402
from anc_audio.acoustics.sources import Source  # noqa: E402
from anc_audio.calibration import matching  # noqa: E402
from anc_audio.errors import RigError  # noqa: E402
from anc_audio.geometry import Body  # noqa: E402
from anc_audio.surface_mesh import SurfaceMesh, subdivided  # noqa: E402

SIZE = (0.4, 0.3, 0.2)


def _write(path, vertices, faces, **kw):
    trimesh.Trimesh(vertices, faces, process=False).export(path, **kw)
    return path


def _box(h=0.1, center=(0.0, 0.0, 0.0)):
    return bem.box_mesh(SIZE, h, center)


def _edges_twice(faces):
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    return np.all(np.unique(edges, axis=0, return_counts=True)[1] == 2)


def _touching_boxes():
    v, f = _box()
    return np.concatenate([v, v + [0.4, 0.3, 0.0]]), np.concatenate([f, f + len(v)])  # one edge shared


def _corner_to_corner():
    v, f = _box()
    return np.concatenate([v, v + SIZE]), np.concatenate([f, f + len(v)])  # they touch at (0.2, 0.15, 0.1) only


def _nested():
    v, f = _box()
    return np.concatenate([v, 0.5 * v]), np.concatenate([f, f[:, ::-1] + len(v)])  # a cavity, as CAD exports it


def _pillow():
    return np.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.0, 0.3, 0.0]]), np.array([[0, 1, 2], [0, 2, 1]])


REFUSED = {
    "open": (lambda: (_box()[0], _box()[1][:-1]), "box.stl", "m",
             "not closed: 3 open edges (of one face only), the first from (0.2, 0.15, 0.1) m to (0.1, 0.15, 0.1) m: "
             "a BEM body is a closed surface (close its holes)"),
    "non-manifold": (_touching_boxes, "boxes.obj", "m",
                     "not a 2-manifold: 2 edges of more than two faces, the first from (0.2, 0.15, -0.1) m to "
                     "(0.2, 0.15, 0) m"),
    "winding": (lambda: (_box()[0], np.concatenate([_box()[1][:1, ::-1], _box()[1][1:]])), "box.ply", "m",
                "inconsistent winding: 3 edges traversed the same way by both their faces, the first from "
                "(-0.2, -0.15, -0.1) m to (-0.2, -0.05, -0.1) m: re-export it with consistent normals"),
    "bow tie": (_corner_to_corner, "boxes.stl", "m",
                "not a 2-manifold: 1 vertices where surfaces touch only at a point, the first at (0.2, 0.15, 0.1) m"),
    "not numbers": (lambda: (np.where(np.arange(len(_box()[0]))[:, None] == 7, np.nan, _box()[0]), _box()[1]),
                    "box.obj", "m", "1 vertices with coordinates that are not numbers (NaN or infinite), the first "
                                    "vertex 7"),
    "nested": (_nested, "hollow.ply", "m",
               "its separate bodies overlap: 54 vertices of one are inside another (a cavity, a solid in a solid, or "
               "bodies that cross), the first at (-0.1, -0.075, -0.05) m: a BEM body is one closed surface each, "
               "apart"),
    "flat": (_pillow, "pillow.obj", "m", "a body of it encloses no volume"),
    "units": (lambda: (1000 * _box()[0], _box()[1]), "box.stl", "m",
              "a body 400 m across in units: m is implausible for a rig (between 5 mm and 50 m): did you mean "
              "units: mm? (0.4 m)"),
    "tiny": (_box, "box.stl", "mm",
             "a body 0.0004 m across in units: mm is implausible for a rig (between 5 mm and 50 m): did you mean "
             "units: m? (0.4 m)"),
    "too fine": (lambda: bem.sphere_mesh(0.3, 0.015), "sphere.stl", "m",
                 "8192 elements: a dense BEM takes at most 8000 (decimate it)"),
}


@pytest.mark.parametrize("case", REFUSED)
def test_a_mesh_a_bem_cannot_take_is_refused_in_one_line_naming_the_file(tmp_path, case):
    build, name, units, message = REFUSED[case]
    path = _write(tmp_path / name, *build())
    with pytest.raises(RigError) as err:
        mesh_files.read(path, units)
    assert str(err.value) == f"{path}: {message}"


def test_a_file_that_is_no_mesh_is_refused_in_one_line(tmp_path):
    cases = {tmp_path / "body.step": "a mesh file is one of .stl, .obj, .ply, .msh, not '.step'",
             tmp_path / "gone.stl": "no such mesh file"}
    for path, message in cases.items():
        with pytest.raises(RigError) as err:
            mesh_files.read(path)
        assert str(err.value) == f"{path}: {message}"
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 9\nend_header\n\x00\x01")
    with pytest.raises(RigError, match=r"^" + str(garbage).replace(".", r"\.") + r": not a readable PLY file \("):
        mesh_files.read(garbage)
    (tmp_path / "folder.stl").mkdir()
    not_gmsh = tmp_path / "not-gmsh.msh"
    not_gmsh.write_text("hello\n")
    truncated = tmp_path / "truncated.stl"
    truncated.write_bytes(b"solid".ljust(80, b" ") + np.uint32(1000).tobytes() + bytes(50 * 12))
    for path, message in {tmp_path / "folder.stl": "a folder, not a mesh file",
                          not_gmsh: "not a readable MSH file (not gmsh's format)",
                          truncated: "not a readable STL file (no triangles in it: truncated, or not that format)"
                          }.items():
        with pytest.raises(RigError) as err:
            mesh_files.read(path)
        assert str(err.value) == f"{path}: {message}"
    with pytest.raises(RigError) as err:
        mesh_files.read(tmp_path / "folder.stl", "MM")
    assert str(err.value) == f"{tmp_path / 'folder.stl'}: units 'MM' is not one of: m, cm, mm, in"
    meshio = pytest.importorskip("meshio")
    lines = tmp_path / "lines.msh"
    meshio.write(lines, meshio.Mesh(np.eye(3), [("line", np.array([[0, 1], [1, 2]]))]), file_format="gmsh22")
    with pytest.raises(RigError) as err:
        mesh_files.read(lines)
    assert str(err.value) == f"{lines}: no triangles in it (a surface mesh is needed, not line)"


def test_what_is_mended_is_said_in_one_line_each(tmp_path):
    v, f = _box()
    stl = _write(tmp_path / "box.stl", v, f)
    m = mesh_files.read(stl)
    assert m.notes == (f"{stl}: merged 258 duplicate vertices (the triangles' shared corners, within 0.0004 mm)",)
    assert len(m.vertices) == len(v) and _edges_twice(m.faces) and m.volume() == pytest.approx(np.prod(SIZE))

    sliver = np.concatenate([v, v[:1] + 1e-9])  # a corner exported twice, a hair apart, in a triangle of no area
    inward = _write(tmp_path / "inward.obj", sliver, np.concatenate([f[:, ::-1], [[0, len(v), 5]]]))
    m = mesh_files.read(inward)
    assert m.notes == (f"{inward}: merged 1 duplicate vertices (the triangles' shared corners, within 0.0004 mm)",
                       f"{inward}: dropped 1 degenerate triangles (no area)",
                       f"{inward}: its normals pointed inwards: flipped")
    assert len(m.faces) == len(f) and m.volume() == pytest.approx(np.prod(SIZE))

    w, g = bem.box_mesh((0.1, 0.1, 0.1), 0.05, (0.6, 0.0, 0.0))
    two = _write(tmp_path / "two.ply", np.concatenate([v, w]), np.concatenate([f, g[:, ::-1] + len(v)]))
    m = mesh_files.read(two)
    assert m.notes == (f"{two}: 2 separate bodies (they scatter together)",
                       f"{two}: its normals pointed inwards on 1 of its bodies: flipped")
    assert m.volume() == pytest.approx(np.prod(SIZE) + 1e-3)


def test_a_gmsh_file_of_quads_and_triangles_and_a_stray_vertex_is_its_surface(tmp_path):
    """Quads are cut along a diagonal; a vertex no face uses (far away) is not the body's; a body far from its
    file's origin is said."""
    meshio = pytest.importorskip("meshio")
    v, f = bem.box_mesh(SIZE, 0.1)
    t = trimesh.Trimesh(v, f, process=False)
    path = tmp_path / "box.msh"
    meshio.write(path, meshio.Mesh(np.concatenate([v, [[500.0, 0.0, 0.0]]]) + [10.0, 0.0, 0.0],
                                   [("triangle", f)]), file_format="gmsh22")
    m = mesh_files.read(path)
    assert m.volume() == pytest.approx(t.volume) and len(m.vertices) == len(v)
    assert m.notes == (f"{path}: its origin, which the rig's center places, is 10 m from the body's middle (10, 0, "
                       f"0) m: a body 0.4 m across",)
    sq = tmp_path / "square.msh"  # a cube of six quads
    cube = np.array([[x, y, z] for x in (0, 0.2) for y in (0, 0.2) for z in (0, 0.2)])
    quads = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]])
    meshio.write(sq, meshio.Mesh(cube, [("quad", quads)]), file_format="gmsh22")
    m = mesh_files.read(sq)
    assert len(m.faces) == 12 and m.volume() == pytest.approx(0.008)


def test_mm_and_m_files_of_one_body_are_one_body(tmp_path):
    """One body in metres and in millimetres (text files: the same numbers) is one mesh, whatever its file is
    called and however it numbers its vertices (an STL's are numbered as they are merged); in inches (8 digits
    in the file) its corners are within 1e-8 m; in a binary STL (float32) 2e-8 m."""
    v, f = _box()
    in_m = mesh_files.read(_write(tmp_path / "m.obj", v, f), "m")
    in_mm = mesh_files.read(_write(tmp_path / "mm.obj", 1000 * v, f), "mm")
    assert in_m == in_mm and len({in_m, in_mm}) == 1 and in_m.name != in_mm.name  # its content, not its file
    assert mesh_files.read(_write(tmp_path / "m.stl", v, f, file_type="stl_ascii")) == in_m
    for name, scale, units, tol in (("in.obj", 1 / 0.0254, "in", 1e-8), ("mm.stl", 1000.0, "mm", 2e-8)):
        other = mesh_files.read(_write(tmp_path / name, scale * v, f), units)
        corners = other.vertices[other.faces]  # face by face, corner by corner (an STL numbers its vertices anew)
        assert np.abs(corners - in_m.vertices[in_m.faces]).max() < tol
    assert in_m != mesh_files.read(_write(tmp_path / "other.obj", 1.01 * v, f))


def test_a_mesh_body_has_the_geometry_of_the_shape_it_meshes():
    """Distances (signed by the winding number), area, lowest point against a rotated, placed box."""
    v, f = _box()
    mesh = SurfaceMesh(v, f)
    placed = dict(center=(0.3, -0.2, 0.5), rotation_deg=(30.0, 10.0, -20.0))
    as_mesh, box = Body("mesh", SIZE, mesh=mesh, **placed), Body("box", SIZE, **placed)
    pts = np.random.default_rng(1).uniform(-0.4, 0.4, (200, 3)) + placed["center"]
    assert np.abs(as_mesh.distance(pts) - box.distance(pts)).max() < 1e-12
    assert (as_mesh.distance(pts) < 0).sum() > 5  # some inside
    assert as_mesh.area() == pytest.approx(box.area(), rel=1e-12)
    assert as_mesh.lowest_z() == pytest.approx(box.lowest_z(), abs=1e-12)
    np.testing.assert_allclose(mesh.winding_number([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]), [1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("m", [1, 2, 3])
def test_cutting_each_element_in_m_squared_keeps_the_surface(m):
    v, f = bem.sphere_mesh(0.3, 0.2)
    w, g = subdivided(v, f, m)
    assert len(g) == m * m * len(f) and _edges_twice(g)
    assert len(w) == len(g) // 2 + 2  # Euler: a closed surface of genus 0
    a, b, c = (w[g[:, i]] for i in range(3))
    assert np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6 == pytest.approx(SurfaceMesh(v, f).volume(), 1e-12)
    assert SurfaceMesh(w, g).area() == pytest.approx(SurfaceMesh(v, f).area(), 1e-12)
    assert SurfaceMesh(v, f).cuts(SurfaceMesh(v, f).longest_edge() / m) == m


def test_a_cabinet_meets_a_mesh_body_exactly_where_it_meets_the_box_it_meshes():
    """The triangles' separating axis test against the boxes' (no clearance), 300 random cabinets; a cabinet
    inside the body is not apart from it."""
    rng = np.random.default_rng(4)
    box = Body("box", SIZE, (0.0, 0.1, 0.0), (25.0, 10.0, 5.0))
    mesh = Body("mesh", SIZE, box.center, box.rotation_deg, SurfaceMesh(*_box(0.15)))
    agree = []
    for _ in range(300):
        cab = Body("box", tuple(rng.uniform(0.05, 0.3, 3)), tuple(rng.uniform(-0.5, 0.5, 3)),
                   tuple(rng.uniform(-90, 90, 3)))
        agree.append(cabinets.mesh_apart(cab, mesh, 0.0) == cabinets.boxes_apart(box, cab, 0.0))
    assert all(agree)
    inside = Body("box", (0.05, 0.05, 0.05), box.center)
    assert not cabinets.mesh_apart(inside, mesh) and not cabinets.apart_from_body(inside, mesh)


def _mesh_rig(make_rig, tmp_path, vertices, faces, name="body.stl", **changes):
    _write(tmp_path / name, vertices, faces)
    return make_rig(scene__body={"shape": "mesh", "file": name, "units": "m"}, **changes)


def test_a_rig_reads_its_mesh_beside_it_and_check_says_what_was_done(make_rig, tmp_path):
    rig = _mesh_rig(make_rig, tmp_path, *bem.sphere_mesh(0.3, 0.2))
    assert rig.scene.body.shape == "mesh" and rig.scene.body.size == pytest.approx((0.6, 0.6, 0.6))
    body = report.check_summary(rig)["body"]
    stl = str(tmp_path / "body.stl")
    assert body["mesh"]["file"] == stl and body["mesh"]["elements"] == 128
    assert body["mesh"]["notes"] == [
        f"{stl}: merged 318 duplicate vertices (the triangles' shared corners, within 0.0006 mm)",
        f"{stl}: its elements (edges up to 173 mm) are coarser than 10 per wavelength at 600 Hz need (edges up to "
        f"80.9 mm): the BEM cuts each in up to 9 (1152 elements at the band's top)"]
    again = _mesh_rig(make_rig, tmp_path, *bem.sphere_mesh(0.3, 0.2), name="elsewhere.stl")
    assert again.hash() == rig.hash()  # its content, not its file
    assert matching.key_hash(matching.rig_key(again)) == matching.key_hash(matching.rig_key(rig))
    assert scene.spec_from_rig(again).key([100.0]) == scene.spec_from_rig(rig).key([100.0])
    assert make_rig().hash() != rig.hash()


def test_a_mesh_rig_is_refused_in_one_line(make_rig, tmp_path):
    rig_file = tmp_path / "sphere-test.yaml"
    with pytest.raises(RigError) as err:
        _mesh_rig(make_rig, tmp_path, *bem.sphere_mesh(0.3, 0.2), scene__band_hz=[40, 3000])
    assert str(err.value) == (
        f"{rig_file}: scene.body.file: {tmp_path / 'body.stl'}: its elements (edges up to 173 mm) are coarser than "
        f"10 per wavelength at 3000 Hz need (edges up to 16.2 mm), and cutting each in 121 would make 15488 "
        f"elements (at most 8000): mesh it with edges of at most 16.2 mm")
    with pytest.raises(RigError) as err:
        _mesh_rig(make_rig, tmp_path, _box()[0], _box()[1][:-1])
    assert str(err.value).startswith(f"{rig_file}: scene.body.file: {tmp_path / 'body.stl'}: not closed: 3 open")
    cases = {"scene__body": ({"shape": "mesh"}, "scene.body.file: a mesh body needs its file (STL, OBJ, PLY or gmsh "
                                                ".msh), relative to the rig file"),
             "scene__body__units": ("ft", "scene.body.units: 'ft' is not one of: m, cm, mm, in"),
             "scene__body__radius": (0.3, "scene.body.radius: a mesh takes file, units, not radius")}
    _write(tmp_path / "body.stl", *bem.sphere_mesh(0.3, 0.2))
    for key, (value, message) in cases.items():
        changes = {"scene__body": {"shape": "mesh", "file": "body.stl"}}
        if key == "scene__body":
            changes[key] = value
        else:
            changes["scene__body"][key.rsplit("__", 1)[1]] = value
        with pytest.raises(RigError) as err:
            make_rig(**changes)
        assert str(err.value) == f"{rig_file}: {message}"
    with pytest.raises(RigError) as err:
        make_rig(scene__body={"shape": "mesh", "file": "body.stl"},
                 scene__inner={"contour": {"offset": 0.1, "count": 4}})
    assert str(err.value) == (f"{rig_file}: scene.inner.contour: a contour follows a box's or a sphere's "
                              f"cross-section, not a mesh's: give points, an arc or a lattice")


@pytest.mark.slow
def test_a_box_written_as_stl_and_read_back_has_the_built_in_boxs_scene(tmp_path):
    sources = (Source("point", (0.9, 0.2, 0.1), 1.2), Source("plane_wave", (-1.0, 0.0, 0.0), 1.0))
    receivers = ((0.45, 0.0, 0.0), (0.0, 0.6, 0.1), (-0.7, 0.1, -0.2))
    box = Body("box", SIZE, (0.05, 0.0, 0.0), (15.0, 0.0, 0.0))
    f = 400.0
    built_in = scene.SceneSpec(box, "bem", sources, receivers, 343.0)
    h = scene.mesh_size(built_in, f, np.asarray(receivers))
    mesh = mesh_files.read(_write(tmp_path / "box.stl", *bem.box_mesh(SIZE, h)))
    as_file = scene.SceneSpec(Body("mesh", SIZE, box.center, box.rotation_deg, mesh), "bem", sources, receivers,
                              343.0)
    assert len(bem.body_mesh(as_file.body, h)[1]) == len(bem.body_mesh(box, h)[1])  # no cut: the same elements
    ref, got = scene.transfer_at(built_in, f), scene.transfer_at(as_file, f)
    scattered = ref[0] - ref[1]
    assert np.abs((got[0] - got[1]) - scattered).max() < 1e-5 * np.abs(scattered).max()  # float32 corners


@pytest.mark.slow
def test_a_sphere_read_from_a_gmsh_file_scatters_as_the_series():
    meshio = pytest.importorskip("meshio")
    import tempfile
    from pathlib import Path

    v, f = bem.sphere_mesh(0.3, 0.05)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "sphere.msh"
        meshio.write(path, meshio.Mesh(100 * v, [("triangle", f)]), file_format="gmsh22")
        body = Body("mesh", (0.6,) * 3, (0.1, 0.0, 0.0), mesh=mesh_files.read(path, "cm"))
    rng = np.random.default_rng(2)
    d = rng.normal(size=(10, 3))
    pts = 0.3 * d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(1.2, 3.0, (10, 1)) + body.center
    sources = (Source("plane_wave", (1.0, 0.0, 0.0)), Source("point", (1.2, 0.5, 0.3)))
    k = 2 * np.pi * 500.0 / 343.0  # ka = 2.7
    got = scene.Scatterer(scene.SceneSpec(body, "bem", sources, tuple(map(tuple, pts)), 343.0), 500.0,
                          pts).scattered(pts, sources)
    ref = sphere.scattered(pts, sources, k, 0.3, body.center)
    for s in range(len(sources)):
        assert np.abs(got[:, s] - ref[:, s]).max() < 0.02 * np.abs(ref[:, s]).max(), s
