"""Shared fixtures: small scenes that the exact sphere series computes in milliseconds."""

import numpy as np
import pytest

from anc_audio.acoustics.scene import SceneSpec
from anc_audio.acoustics.sources import Source
from anc_audio.geometry import Body

C = 343.2


@pytest.fixture
def sphere_spec():
    """A rigid sphere of radius 0.5 m, three monopoles and six receivers around it."""
    rng = np.random.default_rng(1)
    rec = rng.normal(size=(6, 3))
    rec *= rng.uniform(0.7, 3.0, (6, 1)) / np.linalg.norm(rec, axis=1, keepdims=True)
    src = rng.normal(size=(3, 3))
    src *= rng.uniform(0.8, 4.0, (3, 1)) / np.linalg.norm(src, axis=1, keepdims=True)
    sources = tuple(Source("point", tuple(p), 1.204) for p in src)
    return SceneSpec(Body("sphere", (1.0, 1.0, 1.0)), "series", sources, tuple(map(tuple, rec)), C)
