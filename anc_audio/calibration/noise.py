"""The noise a calibration of a simulated rig will measure, predicted from the rig alone (for the study).

The simulator adds, at every mic, background noise and the mic's self-noise (``scene.noise``), white
up to its internal rate's Nyquist frequency; a calibration measures every FRF from a take of one sweep
(``calibration.sweep_s``, ``level_dbfs``, ``tail_s``) through :meth:`Measurement.frf`, and its noise
floor from a silent take through the same estimator. Here that silent take is drawn (seeded) at the
same level and through the same estimator, so that the floor is the one the calibration will read; the
scattered field S_out it regularises against is in full scale per full-scale drive, which is the
scene's field (the study's units: pascals per unit source) times the loudspeaker's volume acceleration
at full scale (``scene.loudspeaker_pa_at_1m``) and response (``scene.loudspeaker_band_hz``) over the
mic's full scale (``scene.mic_full_scale_pa``), nominal gains.
"""

import numpy as np

from ..backends.sim_paths import loudspeaker_response
from ..backends.simulator import converters
from .measure import Measurement

P_REF = 20e-6
COLUMNS = 16  # silent takes drawn at once ...
NEIGHBOURS = 3  # ... and grid frequencies on either side averaged: 112 draws of the floor, +-0.4 dB


class _Rate:
    """What a Measurement needs of a backend to set itself up: the rate."""

    def __init__(self, rate_hz):
        self.samplerate_hz = rate_hz


def noise_norm(rig, frequency_hz, seed=0):
    """Expected Frobenius norm of the noise in S_out (outer mics x actuators, present minus removed) at
    `frequency_hz`, in the scene's units (pascals per unit source), as the rig's calibration on the simulator
    will measure it (see the module)."""
    sc = rig.scene
    m = Measurement(rig, _Rate(rig.device.samplerate_hz), prompt=None)
    sweep = m.sweep()
    n = len(sweep) + m.tail
    factor, _, _ = converters(rig)
    background = (P_REF * 10 ** (sc.noise.background_db_spl / 20)) ** 2
    self_noise = (P_REF * 10 ** (sc.noise.mic_self_db_spl / 20)) ** 2 / factor
    sigma = np.sqrt(background + self_noise) / sc.mic_full_scale_pa  # full scale, per device sample
    rng = np.random.default_rng(seed)
    low = rng.standard_normal((-(-n // factor), COLUMNS)) * sigma  # white at the internal rate ...
    spectrum = np.fft.rfft(low, axis=0)
    up = np.zeros((len(low) * factor // 2 + 1, COLUMNS), complex)
    up[:len(spectrum)] = spectrum
    silent = np.fft.irfft(up, len(low) * factor, axis=0)[:n] * factor  # ... band-limited at the device rate
    floor = np.abs(m.frf(silent, sweep))  # (F, COLUMNS)
    i = int(np.argmin(np.abs(m.frequencies - frequency_hz)))
    near = floor[max(i - NEIGHBOURS, 0):i + NEIGHBOURS + 1]
    per_frf = np.sqrt(np.mean(near ** 2))  # one FRF's floor, full scale per full-scale drive
    outer, actuators = len(sc.outer), len(sc.actuators)
    return float(per_frf * np.sqrt(2 * outer * actuators) / full_scale_per_unit(rig, m.frequencies[i]))


def full_scale_per_unit(rig, frequency_hz):
    """What a calibration's actuator FRF (full scale per full-scale drive) reads per unit of the scene's
    field (pascals per unit source), nominal gains: the loudspeaker's volume acceleration at full scale and
    its response, over the mic's full scale."""
    sc = rig.scene
    qdot = sc.loudspeaker_pa_at_1m * 4 * np.pi / sc.density
    response = loudspeaker_response([frequency_hz], sc.loudspeaker_band_hz, sc.loudspeaker)[0]
    return float(qdot * abs(response) / sc.mic_full_scale_pa)
