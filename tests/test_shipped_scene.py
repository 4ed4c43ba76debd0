"""The scene caches shipped with the bundled rigs are what the code computes today."""

from pathlib import Path

import numpy as np
import pytest

from anc_audio import rig
from anc_audio.acoustics import scene

pytestmark = pytest.mark.slow
RIG = Path(__file__).resolve().parent.parent / "rigs" / "paper-config3.yaml"


def test_shipped_cache_matches_a_recomputation_at_two_frequencies():
    r = rig.load(RIG)
    spec = scene.spec_from_rig(r)
    freqs = scene.frequency_grid(r.scene.band_hz, r.scene.frequency_step_hz)
    path = scene.cache_path(spec, freqs, scene.default_cache_dir(r), r.name)
    assert path.exists(), f"{path} is missing or stale: run `anc-audio scene {r.name}` and commit it"
    shipped = scene.load_or_compute(spec, freqs, scene.default_cache_dir(r), r.name)
    assert shipped.from_cache
    for f in (280.0, 450.0):
        i = int(np.argmin(np.abs(freqs - f)))
        present, removed, elements = scene.transfer_at(spec, freqs[i])
        assert elements == shipped.elements[i]
        assert np.allclose(present, shipped.present[i], rtol=1e-7, atol=1e-12)
        assert np.allclose(removed, shipped.removed[i], rtol=1e-12, atol=0)


def test_the_acoustic_variants_scene_is_shipped_and_is_paper_config3s_with_one_more_receiver():
    """paper-config3-acoustic's scene (its reference mic one more receiver) is shipped, and its mics' transfer
    matrices are paper-config3's own: the same BEM solutions evaluated at one more point."""
    base, acoustic = (rig.load(RIG.with_name(f"{n}.yaml")) for n in ("paper-config3", "paper-config3-acoustic"))
    freqs = scene.frequency_grid(base.scene.band_hz, base.scene.frequency_step_hz)
    a, b = (scene.cached(scene.spec_from_rig(r), freqs, scene.default_cache_dir(r), r.name) for r in (base, acoustic))
    assert a is not None and b is not None, "a shipped scene is missing: run `anc-audio scene RIG` and commit it"
    mics = a.present.shape[1]
    assert b.present.shape[1] == mics + 1
    for x, y in ((a.present, b.present), (a.removed, b.removed)):
        assert np.allclose(y[:, :mics], x, rtol=1e-7, atol=1e-12)


def test_paper_labs_scene_and_its_knocked_mics_are_shipped_and_are_what_the_code_computes():
    """paper-lab's scene (a box resting on a floor, 15 cabinets with their images) is shipped with its knocked
    mics' (computed in the same solves), and matches a recomputation at the control tone."""
    from anc_audio.backends.lab_drift import knocked_scenes

    r = rig.load(RIG.with_name("paper-lab.yaml"))
    spec = scene.spec_from_rig(r)
    freqs = scene.frequency_grid(r.scene.band_hz, r.scene.frequency_step_hz)
    shipped = scene.cached(spec, freqs, scene.default_cache_dir(r), r.name)
    (knocked_spec,) = knocked_scenes(r.scene, spec)
    knocked = scene.cached(knocked_spec, freqs, scene.default_cache_dir(r), r.name)
    assert shipped is not None and knocked is not None, "run `anc-audio scene paper-lab` and commit rigs/cache"
    i = int(np.argmin(np.abs(freqs - r.control.frequency_hz)))
    present, removed, elements = scene.transfer_at(spec, freqs[i])
    assert elements == shipped.elements[i]
    assert np.allclose(present, shipped.present[i], rtol=1e-7, atol=1e-12)
    assert np.allclose(removed, shipped.removed[i], rtol=1e-7, atol=1e-12)
    assert not np.allclose(knocked.present[i], shipped.present[i], rtol=1e-4, atol=0)  # a knock of up to 1 mm
    assert np.allclose(knocked.present[i], shipped.present[i], rtol=0.05, atol=0)


def test_the_hull_models_scene_is_shipped_and_is_what_the_code_computes_from_its_mesh_file():
    """hull-model's body is a binary STL in millimetres (rigs/meshes/suboff-1to4.stl, 2112 triangles): its
    shipped scene matches a recomputation at the control tone, the BEM on the file's own elements."""
    r = rig.load(RIG.with_name("hull-model.yaml"))
    assert r.scene.body.shape == "mesh" and len(r.scene.body.mesh.faces) == 2112
    spec = scene.spec_from_rig(r)
    freqs = scene.frequency_grid(r.scene.band_hz, r.scene.frequency_step_hz)
    shipped = scene.cached(spec, freqs, scene.default_cache_dir(r), r.name)
    assert shipped is not None, "run `anc-audio scene hull-model` and commit rigs/cache"
    i = int(np.argmin(np.abs(freqs - r.control.frequency_hz)))
    present, removed, elements = scene.transfer_at(spec, freqs[i])
    assert elements == shipped.elements[i] == 2112
    assert np.allclose(present, shipped.present[i], rtol=1e-7, atol=1e-12)
    assert np.allclose(removed, shipped.removed[i], rtol=1e-12, atol=0)
