"""A model of the sources' direct field, and how far it is off (issue 31): what an in-situ separation subtracts.

The direct field of every source at every mic, as a model predicts it: each
source's free-field response (with a gain and a phase error) propagated from
where the model puts the source to where it puts the mic. On a simulated rig the
model's errors are drawn once from the scene's seed (:func:`draw`: uniform in
+- ``scene.source_model_error``'s gain and phase, the acoustic centre's offset
and each mic's, ``scene.position_error_m``, uniform in a ball), and the model is
the scene's own removed field times :func:`factors`. The simulator
(:meth:`~anc_audio.backends.simulator.Simulator.source_model`) and the study
(:func:`~anc_audio.study.run_case`) both use it, so they separate alike.
"""

from dataclasses import dataclass

import numpy as np

from .sources import Source, incident


@dataclass(frozen=True)
class Errors:
    """One draw of a source model's errors: per source a gain (factor) and a phase (rad) and its acoustic
    centre's offset (m; none for a plane wave), per mic its offset from where the rig says (m)."""

    gain: np.ndarray
    phase: np.ndarray
    source_offset: np.ndarray
    mic_offset: np.ndarray


def draw(scene, sources, mics):
    """The seeded errors of `scene` (rig.Scene) for `sources` sources and `mics` mics (a stream of its own: the
    simulator's gains and noise are unchanged by it)."""
    err = scene.source_model_error
    rng = np.random.default_rng(np.random.SeedSequence(scene.seed).spawn(3)[2])

    def ball(n, radius):
        v = rng.standard_normal((n, 3))
        return v / np.linalg.norm(v, axis=1, keepdims=True) * (radius * rng.uniform(0, 1, (n, 1)) ** (1 / 3))

    gain = 10 ** (rng.uniform(-err.gain_db, err.gain_db, sources) / 20)
    phase = np.deg2rad(rng.uniform(-err.phase_deg, err.phase_deg, sources))
    return Errors(gain, phase, ball(sources, err.position_m), ball(mics, scene.position_error_m))


def factors(spec, errors, k, mics):
    """The model's direct field over the true one (mics x sources) at wavenumber `k`: its gain and phase times the
    propagation from the model's places, ``incident(x + d_mic, model sources) / incident(x, sources)`` (a point
    source's 1/r and delay, a plane wave's delay; a floor's image moves with them). The first `mics` receivers of
    `spec` (SceneSpec) are the mics."""
    x = np.asarray(spec.receivers)[:mics]
    model = [Source(s.kind, tuple(np.asarray(s.position) + d) if s.kind == "point" else s.position, s.scale)
             for s, d in zip(spec.sources, errors.source_offset)]
    ratio = incident(x + errors.mic_offset, model, k, spec.floor) / incident(x, spec.sources, k, spec.floor)
    return ratio * (errors.gain * np.exp(1j * errors.phase))[None, :]
