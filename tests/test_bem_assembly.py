"""The fused Burton-Miller assembly against bempp-cl's operators, and a scene's frequencies grouped by mesh."""

import numpy as np
import pytest

pytest.importorskip("bempp_cl")

from anc_audio.acoustics import bem, scene  # noqa: E402
from anc_audio.acoustics.sources import Source  # noqa: E402
from anc_audio.geometry import Body, Floor  # noqa: E402

C = 343.0


def _meshes():
    box = bem.box_mesh((0.5, 0.4, 0.3), 0.13, center=(0.1, 0.0, 0.3),
                       rotation=Body("box", (1, 1, 1), rotation_deg=(10.0, 20.0, 30.0)).rotation())
    resting = bem.with_image(*bem.box_mesh((0.4, 0.3, 0.2), 0.11, center=(0.0, 0.0, 0.1)), Floor(0.0))
    return {"rotated box": box, "sphere": bem.sphere_mesh(0.3, 0.15), "box resting on a floor, with its image":
            resting, "round cylinder": bem.cylinder_mesh(0.15, 0.6, 0.12, round_caps=True)}


@pytest.mark.parametrize("coupling", [1.0, 0.0])
def test_the_fused_assembly_is_bempps_weak_form(coupling):
    """1/2 M - K + eta W assembled in one pass for three wavenumbers equals bempp-cl's operators one by one, to
    rounding, on meshes of every kind the scenes use (a body and its image included)."""
    ks = 2 * np.pi * np.array([180.0, 230.0, 280.0]) / C
    for name, (verts, elems) in _meshes().items():
        _, space = bem.p1_space(verts, elems)
        fused = bem.assemble(space, ks, coupling)
        ref = bem.assemble(space, ks, coupling, assembly="bempp")
        for j in range(len(ks)):
            err = np.abs(fused[j] - ref[j]).max() / np.abs(ref[j]).max()
            assert err < 1e-12, (name, j, err)


def test_the_even_part_over_a_floor_is_assembled_alike_by_both():
    """Over a floor the fused assembly integrates the upper half's test elements only and folds each column with
    its mirror's: the same matrices as bempp-cl's whole operators reduced alike, to rounding. A resting body's
    functions on the floor live on both halves: bempp-cl's row of one is its integral over both, halved, which
    is the upper half's only to the symmetry of its singular rules (they follow an element's vertex order,
    which the image reverses)."""
    floor = Floor(0.0)
    ks = 2 * np.pi * np.array([190.0, 260.0]) / C
    resting = bem.with_image(*bem.box_mesh((0.4, 0.3, 0.2), 0.11, center=(0.0, 0.0, 0.1)), floor)
    clear = bem.with_image(*bem.sphere_mesh(0.2, 0.12, center=(0.1, 0.0, 0.35)), floor)
    for name, (verts, elems) in {"resting": resting, "clear": clear}.items():
        _, space = bem.p1_space(verts, elems)
        mirror = bem.floor_mirror(space, floor)
        on_floor = int(np.sum(mirror.images == mirror.rows))
        assert (on_floor > 0) == (name == "resting")
        assert 2 * len(mirror.rows) - on_floor == space.global_dof_count  # each dof above the floor and its image
        fused = bem.assemble(space, ks, mirror=mirror)
        ref = bem.assemble(space, ks, assembly="bempp", mirror=mirror)
        assert fused.shape == (len(ks), len(mirror.rows), len(mirror.rows))
        on = mirror.images == mirror.rows
        assert np.abs(fused - ref)[:, ~on].max() < 1e-12 * np.abs(ref).max(), name
        if on.any():
            assert np.abs(fused - ref)[:, on].max() < 1e-4 * np.abs(ref).max()


def test_a_mesh_that_is_not_its_own_image_has_no_even_part():
    verts, elems = bem.box_mesh((0.4, 0.3, 0.2), 0.12, center=(0.0, 0.0, 0.5))
    _, space = bem.p1_space(*bem.with_image(verts, elems, Floor(0.1)))
    with pytest.raises(ValueError, match=r"^BemSolver: the mesh is not its own image in the floor \(with_image "
                                         r"makes one that is\)$"):
        bem.floor_mirror(space, Floor(0.0))


def test_unequally_spaced_wavenumbers_are_assembled_in_runs_of_equal_steps():
    verts, elems = bem.box_mesh((0.4, 0.3, 0.2), 0.12)
    _, space = bem.p1_space(verts, elems)
    ks = np.array([1.0, 2.0, 3.0, 5.0, 7.0, 7.5, 11.0])
    together = bem.assemble(space, ks)
    alone = np.stack([bem.assemble(space, [k])[0] for k in ks])
    assert np.abs(together - alone).max() < 1e-13 * np.abs(alone).max()
    with pytest.raises(ValueError, match="equally spaced"):
        bem.burton_miller_matrices(space, ks)
    with pytest.raises(ValueError, match=r"assembly must be one of \('fused', 'bempp'\), not 'fmm'"):
        bem.assemble(space, ks, assembly="fmm")


def _spec(**kw):
    sources = (Source("point", (0.9, 0.2, 0.1), 1.2), Source("plane_wave", (-1.0, 0.0, 0.0), 1.0))
    receivers = ((0.45, 0.0, 0.0), (0.0, 0.6, 0.1), (-0.7, 0.1, -0.2))
    return scene.SceneSpec(Body("box", (0.5, 0.4, 0.3)), "bem", sources, receivers, C, **kw)


def test_several_frequencies_solved_together_equal_each_alone():
    """Frequencies that share a mesh are assembled together; their transfers are those of each frequency
    alone (its own solver), and so are those of frequencies with meshes of their own."""
    spec = _spec()
    freqs = np.array([100.0, 120.0, 140.0, 400.0, 700.0, 720.0])
    groups = scene.mesh_groups(spec, freqs, np.asarray(spec.receivers))
    assert any(len(ix) > 1 for ix, _ in groups) and len(groups) > 1  # both kinds are here
    together = scene.transfers_at(spec, freqs)
    for f, (present, removed, elements) in zip(freqs, together):
        alone = scene.transfer_at(spec, f)
        assert elements == alone[2] and np.array_equal(removed, alone[1])
        assert np.abs(present - alone[0]).max() < 1e-12 * np.abs(alone[0]).max()


def test_the_plan_groups_frequencies_by_mesh_costliest_first(monkeypatch):
    spec = _spec()
    freqs = 10.0 * np.arange(1, 76)
    pts = np.asarray(spec.receivers)
    jobs = scene.plan(spec, freqs)
    assert sorted(i for job in jobs for i in job) == list(range(len(freqs)))  # each frequency once
    dofs = []
    for job in jobs:
        meshes = [scene.bem_mesh(spec, freqs[i], pts) for i in job]
        assert len(job) <= scene.TOGETHER
        assert all(np.array_equal(m[1], meshes[0][1]) and m[2] == meshes[0][2] for m in meshes)  # one mesh
        dofs.append(len(meshes[0][0]) ** 2 * len(job))
    assert dofs == sorted(dofs, reverse=True) and len(jobs) < len(freqs)
    monkeypatch.setattr(scene, "ASSEMBLY_BYTES", 1)  # no room for two matrices: one frequency per job
    assert len(scene.plan(spec, freqs)) == len(freqs)
