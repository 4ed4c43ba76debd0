"""A loudspeaker driver in its closed box (issue 30, part 2): its second-order high-pass on every source, in
what the simulator plays and what a calibration therefore measures."""

import numpy as np
import pytest

from anc_audio.backends.sim_paths import loudspeaker_response
from anc_audio.backends.simulator import Simulator
from anc_audio.errors import RigError
from anc_audio.rig import Driver


def test_the_drivers_high_pass_is_the_second_order_of_its_resonance_and_q():
    f = np.array([20.0, 80.0, 150.0, 400.0])
    s, w0, q = 2j * np.pi * f, 2 * np.pi * 80.0, 1.2
    want = s**2 / (s**2 + s * w0 / q + w0**2)
    band = (60.0, 5000.0)
    without = loudspeaker_response(f, band)
    got = loudspeaker_response(f, band, Driver(80.0, 1.2))
    lp_only = without * (s**2 + s * 2 * np.pi * 60 * np.sqrt(2) + (2 * np.pi * 60) ** 2) / s**2
    np.testing.assert_allclose(got, want * lp_only, rtol=1e-12)
    assert abs(got[1]) == pytest.approx(1.2 * abs(lp_only[1]), rel=1e-12)  # at resonance: Q


def test_every_path_the_simulator_plays_carries_the_drivers_response(make_rig, scene_cache):
    plain = Simulator(make_rig(), noise=False, cache_dir=scene_cache)
    boxed = Simulator(make_rig(scene__loudspeaker={"resonance_hz": 110.0, "q": 1.1}), noise=False,
                      cache_dir=scene_cache)
    f = np.array([150.0, 220.0, 280.0, 400.0])
    ratio = boxed.transfer(f) / plain.transfer(f)  # mics x sources (actuators, primary), body present
    band = plain.rig.scene.loudspeaker_band_hz
    want = loudspeaker_response(f, band, Driver(110.0, 1.1)) / loudspeaker_response(f, band)
    assert np.max(np.abs(ratio / want[:, None, None] - 1)) < 2e-3
    assert np.max(np.abs(want - 1)) > 0.05  # the driver is heard


@pytest.mark.parametrize("value, message", [
    ({"resonance_hz": 700.0, "q": 0.7}, "<rig>: scene.loudspeaker.resonance_hz: 700 Hz: a driver's resonance is "
                                        "below the top of the scene's band (600 Hz, scene.band_hz)"),
    ({"resonance_hz": 0.0, "q": 0.7}, "<rig>: scene.loudspeaker.resonance_hz: 0 Hz must be above 0 Hz"),
    ({"resonance_hz": 80.0, "q": 0}, "<rig>: scene.loudspeaker.q: 0 must be above 0"),
    ({"resonance_hz": 80.0}, "<rig>: scene.loudspeaker.q: missing required key"),
])
def test_a_bad_driver_is_one_line(make_rig, value, message):
    with pytest.raises(RigError) as exc:
        make_rig(scene__loudspeaker=value)
    assert str(exc.value).replace(str(exc.value).split(":")[0], "<rig>", 1) == message
