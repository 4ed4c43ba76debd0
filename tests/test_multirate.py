"""Stateful decimation and interpolation: equal to NumPy, invariant to the block split, a pure delay in band."""

import numpy as np
import pytest

from anc_audio.dsp.multirate import Decimator, Interpolator, lowpass
from naive import decimate, interpolate

FS, D = 48000, 16


@pytest.fixture(scope="module")
def h():
    return lowpass(FS, 750.0, 2250.0)


def splits(n, rng):
    """Block lengths that cut n samples at random places, including blocks shorter than the factor."""
    cuts = np.sort(rng.choice(np.arange(1, n), size=25, replace=False))
    return np.diff(np.r_[0, cuts, n])


def test_lowpass_is_flat_in_band_and_attenuates_the_aliases(h):
    w = np.exp(-2j * np.pi * np.array([0.0, 300.0, 750.0, 2250.0, 3000.0, 10000.0])[:, None] / FS
               * np.arange(len(h)))
    mag = np.abs(w @ h)
    assert np.allclose(mag[:3], 1.0, atol=2e-3)
    assert np.all(20 * np.log10(mag[3:]) < -59.0)
    assert len(h) % 2 == 1 and np.allclose(h, h[::-1])  # linear phase


@pytest.mark.parametrize("channels", [3, 37, 70])
def test_decimator_equals_numpy_for_any_split(h, channels):
    """One channel to a few panels of the tile's vector lanes, and not a whole number of them (the last panel
    reads past the history's columns); blocks of any number of outputs, a whole number of the tile's windows or
    not."""
    rng = np.random.default_rng(channels)
    x = rng.standard_normal((10000, channels)).astype(np.float32)
    ref = decimate(x, h, D)
    for blocks in (splits(len(x), rng), [64] * (10000 // 64) + [10000 % 64], [1000] * 10):
        dec = Decimator(h, D, list(range(channels)), max_frames=2000)
        out, pos = [], 0
        for b in blocks:
            out.append(dec.process(x[pos:pos + b]).copy())
            pos += b
        assert np.abs(np.concatenate(out) - ref).max() < 1e-5  # float32 sums of unit samples


def test_decimator_takes_the_columns_it_is_given(h):
    x = np.random.default_rng(1).standard_normal((500, 4)).astype(np.float32)
    y = Decimator(h, D, [3, 1], 500).process(x)
    assert np.allclose(y, decimate(x[:, [3, 1]], h, D), atol=1e-5)


def test_interpolator_equals_numpy_for_any_split(h):
    rng = np.random.default_rng(2)
    z = rng.standard_normal((625, 2))
    ref = interpolate(z, h, D)
    n = len(ref)
    for blocks in (splits(n, rng), [64] * (n // 64) + [n % 64], [1000] * 10):
        ip = Interpolator(h, D, 2, max_frames=2000)
        out, used = [], 0
        for b in blocks:
            k = ip.needed(b)
            out.append(ip.process(z[used:used + k], b).copy())
            used += k
        assert used == len(z)
        assert np.abs(np.concatenate(out) - ref).max() < 1e-9


def test_interpolator_refuses_the_wrong_number_of_samples(h):
    ip = Interpolator(h, D, 2, 256)
    with pytest.raises(ValueError, match="256 frames need 16 x 2 low-rate samples"):
        ip.process(np.zeros((15, 2)), 256)


def test_the_cascade_is_a_pure_delay_in_band(h):
    t = np.arange(48000) / FS
    x = (np.sin(2 * np.pi * 280.0 * t) + 0.5 * np.sin(2 * np.pi * 611.0 * t + 1.0)).astype(np.float32)[:, None]
    dec, ip = Decimator(h, D, [0], 48000), Interpolator(h, D, 1, 48000)
    y = ip.process(dec.process(x), 48000)[:, 0]
    delay = int(dec.delay_samples + ip.delay_samples)
    assert delay == len(h) - 1
    err = y[delay + 2000:] - x[2000:len(x) - delay, 0]
    assert np.abs(err).max() < 5e-3  # 0.3 % of the peak: the pass-band ripple of two 60 dB filters


def test_history_priming_continues_a_stream(h):
    """An interpolator primed with the last samples continues exactly like one that saw them all."""
    rng = np.random.default_rng(3)
    z = rng.standard_normal((100, 2))
    a = Interpolator(h, D, 2, 4096)
    a.process(z[:50], 800)
    b = Interpolator(h, D, 2, 4096)
    b.set_history(z[50 - b.history:50], a.phase)
    assert np.allclose(a.process(z[50:], 800), b.process(z[50:], 800), atol=1e-12)
