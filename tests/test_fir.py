"""FRF -> causal FIR: the response is kept in band, and nothing arrives before the direct sound."""

import numpy as np
import pytest

from anc_audio.dsp.fir import frf_to_fir, taper
from anc_audio.acoustics.scene import compute, frequency_grid, transfer_at
from anc_audio.errors import SceneError

LATENCY_S = 0.01  # converter latency in front of every path, as in a simulated rig


@pytest.fixture
def design(sphere_spec):
    f = frequency_grid((40.0, 600.0), 10.0)
    tr = compute(sphere_spec, f)
    arrival = np.stack([s.free_delay_s(sphere_spec.receivers, sphere_spec.speed_of_sound)
                        for s in sphere_spec.sources], axis=1) + LATENCY_S
    response = tr.present * np.exp(-2j * np.pi * f * LATENCY_S)[:, None, None]
    return f, response, arrival


@pytest.mark.parametrize("rate_hz", [3000.0, 4000.0, 48000.0])
def test_fir_response_is_within_one_percent_in_band(sphere_spec, design, rate_hz):
    f, response, arrival = design
    fir = frf_to_fir(f, response, rate_hz, arrival, band_hi=600.0)
    band = f <= 600.0
    err = np.abs(fir.response(f[band]) - response[band]).max(axis=0) / np.abs(response[band]).max(axis=0)
    assert err.max() < 0.01
    # between the grid frequencies too, against the exact series
    mid = f[band][3:-1:7] + 5.0
    exact = np.stack([transfer_at(sphere_spec, fm)[0] * np.exp(-2j * np.pi * fm * LATENCY_S) for fm in mid])
    err = np.abs(fir.response(mid) - exact).max(axis=0) / np.abs(response[band]).max(axis=0)
    assert err.max() < 0.01
    assert fir.taps.shape[-1] <= rate_hz / 10.0 / 2


def test_energy_before_the_direct_sound_is_below_minus_40_db(design):
    f, response, arrival = design
    fir = frf_to_fir(f, response, 4000.0, arrival, band_hi=600.0)
    assert fir.pre_arrival_db.max() < -40.0
    # bulk delays are kept as whole samples ahead of the taps
    assert np.all(fir.delay <= np.floor(arrival * 4000.0))
    first = np.array([[np.argmax(np.abs(fir.impulse(r, s))) for s in range(3)] for r in range(6)])
    # the strongest arrival is the direct sound, or later where the body shadows it
    assert np.all(first >= arrival * 4000.0 - 1.0)
    assert np.median(np.abs(first - arrival * 4000.0)) <= 1.0


def test_a_wrong_delay_is_caught_by_the_pre_arrival_check(design):
    f, response, arrival = design
    fir = frf_to_fir(f, response, 4000.0, arrival + 0.005, band_hi=600.0)
    assert fir.pre_arrival_db.min() > -40.0
    fir = frf_to_fir(f, response, 4000.0, arrival + 0.02, band_hi=600.0)
    assert fir.pre_arrival_db.min() > -10.0
    # the opposite time convention puts the response before t = 0
    fir = frf_to_fir(f, np.conj(response), 4000.0, arrival, band_hi=600.0)
    assert fir.pre_arrival_db.max() > -10.0


def test_taper_is_flat_in_band_and_zero_at_the_top():
    t = taper(np.array([100.0, 600.0, 675.0, 750.0, 800.0]), 600.0, 750.0)
    assert np.allclose(t, [1.0, 1.0, 0.5, 0.0, 0.0])


def test_bad_grids_are_refused(design):
    f, response, arrival = design
    with pytest.raises(SceneError, match="not a multiple of the frequency step"):
        frf_to_fir(f, response, 3005.0, arrival, band_hi=600.0)
    with pytest.raises(SceneError, match="needs the frequencies df, 2 df"):
        frf_to_fir(f + 1.0, response, 3000.0, arrival, band_hi=600.0)
    with pytest.raises(SceneError, match="arrives before t = 0"):
        frf_to_fir(f, response, 3000.0, arrival - 1.0, band_hi=600.0)
