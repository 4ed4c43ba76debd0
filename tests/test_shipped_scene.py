"""The scene cache shipped for paper-config3 is what the code computes today."""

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
