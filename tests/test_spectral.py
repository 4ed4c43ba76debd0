"""H1 against a recorded reference: a delayed path read without bias once the segments are aligned."""

import numpy as np

from anc_audio.dsp.spectral import aligned_response, band_response

FS, SEG = 48000, 4800  # the calibration's 10 Hz grid: 0.1 s segments


def _take(delays, gains, n=FS * 4, seed=1):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal(n + max(delays))
    y = np.stack([g * x[max(delays) - d:max(delays) - d + n] for d, g in zip(delays, gains)], axis=1)
    return x[max(delays):], y


def test_band_response_by_fft_equals_the_explicit_sums():
    x, y = _take([0, 100], [1.0, 0.5])
    y = y + 0.1 * np.random.default_rng(2).standard_normal(y.shape)
    f = np.arange(40.0, 600.0, 10.0)
    H, Sxx = band_response(y, x, f, FS, start=0, stop=len(x), segment=SEG, lag=37)
    # the same sums written out, at frequencies a hair off the FFT grid (the explicit branch)
    H2, _ = band_response(y, x, f + 1e-9, FS, start=0, stop=len(x), segment=SEG, lag=37)
    w = np.hanning(SEG)
    z = np.exp(-2j * np.pi * np.outer(f, np.arange(SEG)) / FS) * w
    sxy, sxx = 0, 0
    for a in range(0, len(x) - 37 - SEG + 1, SEG // 2):
        X = z @ x[a:a + SEG]
        sxy = sxy + np.conj(X)[:, None] * (z @ y[a + 37:a + 37 + SEG])
        sxx = sxx + np.abs(X) ** 2
    ref = np.exp(-2j * np.pi * f * 37 / FS)[:, None] * sxy / sxx[:, None]
    assert np.allclose(H, ref, rtol=1e-9, atol=1e-12) and np.allclose(Sxx, sxx)
    assert np.allclose(H2, ref, rtol=1e-6, atol=1e-9)


def test_aligned_response_reads_delayed_paths_without_bias():
    delays, gains = [720, 150, 400], [0.8, 1.0, 0.3]  # 15 ms, 3 ms, 8 ms
    x, y = _take(delays, gains)
    f = np.arange(40.0, 600.0, 10.0)
    exact = np.array(gains) * np.exp(-2j * np.pi * np.outer(f, delays) / FS)
    plain, _ = band_response(y, x, f, FS, start=0, stop=len(x), segment=SEG)
    assert np.median(np.abs(plain[:, 0] / exact[:, 0])) < 0.9  # unaligned, 15 ms reads 14 % low
    H, _ = aligned_response(y, x, f, FS, SEG)
    assert np.abs(H / exact - 1).max() < 1e-9
