"""Paths as FIRs at the control rate, through the controller's own resampling chain.

The controller sees an actuator path as: its drive at the control rate,
interpolated to the device rate, played, recorded, decimated back (both with
:func:`~anc_audio.dsp.multirate.control_lowpass`). The measured FRFs (device
rate, stream round trip included) times that chain's response are what its
FIRs must match; G maps decimated mics to decimated mics, so the chain cancels
from it. Tonal control needs the complex gain at f0, so the fit is matched
around f0 with the rig's tap count, each path's bulk delay taken from its
group delay there.
"""

import numpy as np

from ..dsp.fir import fit_fir, response
from ..dsp import PASS_FRACTION
from ..dsp.multirate import control_lowpass
from ..dsp.spectral import group_delay_at_s, median_group_delay_s

TONAL_HALF_WIDTH = 2  # grid steps on each side of f0 fitted with full weight
OUT_WEIGHT = 0.03  # weight of the rest of the controller's band
ANCHOR_WEIGHT = 30.0  # f0 itself: the complex gain there is what tonal control needs


def chain_response(frequencies, device_rate_hz, control_rate_hz):
    """Response of the controller's interpolation then decimation at `frequencies`."""
    h = control_lowpass(device_rate_hz, control_rate_hz)
    return response(h, frequencies, device_rate_hz) ** 2


def in_pass_band(frequencies, rate_hz, low_hz=0.0):
    """Mask of the frequencies from `low_hz` up to the controller's pass band at control rate `rate_hz`."""
    return (frequencies >= low_hz) & (frequencies <= PASS_FRACTION * rate_hz)


def tonal_fir(frequencies, resp, rate_hz, *, f0, taps, bulk_delay=True, min_delay=0, track_hz=0.0):
    """FIRs at `rate_hz` matched at and around f0 (f0 itself heavily weighted, full weight within two
    grid steps, light weight elsewhere up to 0.4 times the rate), with `taps` taps. Several tones (`f0` a
    sequence): each heavily weighted, full weight from two steps under the lowest to two over the highest.
    A tone that moves (`track_hz`): full weight from two steps under f0 - track_hz to two over f0 + track_hz.

    With `bulk_delay` the taps follow a delay centred on each path's group
    delay at f0 (a physical path; several tones: its median over them), at least `min_delay` samples;
    without, they start at lag 0 (G, whose entries are not paths and whose group delays mean nothing).
    """
    keep = in_pass_band(frequencies, rate_hz)
    f, r = frequencies[keep], resp[keep]
    step = np.median(np.diff(f)) if len(f) > 1 else 1.0
    tones = np.atleast_1d(np.asarray(f0, float))
    delay = np.zeros(r.shape[1:])
    if bulk_delay:
        gd = np.median([group_delay_at_s(f, r, t) for t in tones], axis=0)
        delay = np.maximum(np.round(gd * rate_hz - (taps - 1) / 2), min_delay) / rate_hz
    band = (tones.min() - track_hz - TONAL_HALF_WIDTH * step, tones.max() + track_hz + TONAL_HALF_WIDTH * step)
    # the tones weigh against the band as one tone does against its five steps (a wider band: more weight)
    weight = ANCHOR_WEIGHT * np.sqrt(max(np.sum((f >= band[0]) & (f <= band[1])) / (2 * TONAL_HALF_WIDTH + 1), 1.0))
    f0 = tones if len(tones) > 1 else float(tones[0])
    return fit_fir(f, r, rate_hz, arrival_s=delay, band_hz=band, taps=taps, lead_s=0.0, stop_weight=OUT_WEIGHT,
                   out_weight=OUT_WEIGHT, anchor=(f0, weight))


def broadband_fir(frequencies, resp, rate_hz, *, band_lo, taps, bulk_delay=True, min_delay=0):
    """Causal FIRs at `rate_hz` fitted by least squares over the band from `band_lo` to 0.4 times the rate
    (the controller's pass band), with `taps` taps after each path's bulk delay (its median group
    delay over the band, less a quarter of the taps, at least `min_delay` samples; none for G)."""
    keep = in_pass_band(frequencies, rate_hz)
    f, r = frequencies[keep], resp[keep]
    delay = np.zeros(r.shape[1:])
    if bulk_delay:
        inband = f >= band_lo
        slope = median_group_delay_s(f[inband], r[inband])
        delay = np.maximum(np.round(slope * rate_hz - taps / 4), min_delay) / rate_hz
    return fit_fir(f, r, rate_hz, arrival_s=delay, band_hz=(band_lo, f[-1]), taps=taps, lead_s=0.0,
                   stop_weight=OUT_WEIGHT, out_weight=OUT_WEIGHT)


def control_firs(frequencies, G, H_i, H_p, *, device_rate_hz, rate, f0, taps, reference="tonal", band_lo=None,
                 track_hz=0.0):
    """G, H_i and H_p as FIRs at the control rate `rate`.

    Parameters
    ----------
    frequencies : ndarray (F,)
    G : ndarray (F, M_o, N_i)
    H_i : ndarray (F, M_o, A), measured at the device rate
    H_p : ndarray (F, N_i, A), measured at the device rate
    device_rate_hz, rate : float
    f0 : float or sequence of float
        Control frequency, or the tones (tonal: matched at each).
    taps : int
    reference : {'tonal', 'broadband'}
        Tonal: matched at and around f0. Broadband: least squares over the band from `band_lo`.
    band_lo : float, optional
        Bottom of the broadband fit (Hz).
    track_hz : float
        Tonal: the tone may move this far from f0 (fitted over the band it spans).

    Returns
    -------
    dict of Fir: 'G', 'H_i', 'H_p'
    """
    chain = chain_response(frequencies, device_rate_hz, rate)[:, None, None]
    if reference == "broadband":
        lo = frequencies[0] if band_lo is None else band_lo
        return {"G": g_fir(frequencies, G, rate, f0=f0, taps=taps, reference=reference, band_lo=lo),
                "H_i": broadband_fir(frequencies, H_i * chain, rate, band_lo=lo, taps=taps),
                "H_p": broadband_fir(frequencies, H_p * chain, rate, band_lo=lo, taps=taps)}
    return {"G": g_fir(frequencies, G, rate, f0=f0, taps=taps, reference=reference, track_hz=track_hz),
            "H_i": tonal_fir(frequencies, H_i * chain, rate, f0=f0, taps=taps, track_hz=track_hz),
            "H_p": tonal_fir(frequencies, H_p * chain, rate, f0=f0, taps=taps, track_hz=track_hz)}


def g_fir(frequencies, G, rate, *, f0, taps, reference="tonal", band_lo=None, track_hz=0.0):
    """G as FIRs at the control rate (no bulk delay: G maps the decimated inner mics to the estimate, both
    through the same filters), tonal or broadband as in :func:`control_firs`."""
    if reference == "broadband":
        lo = frequencies[0] if band_lo is None else band_lo
        return broadband_fir(frequencies, G, rate, band_lo=lo, taps=taps, bulk_delay=False)
    return tonal_fir(frequencies, G, rate, f0=f0, taps=taps, bulk_delay=False, track_hz=track_hz)


def block_samples(device_rate_hz, control_rate_hz, blocksize):
    """The most control samples one stream block of `blocksize` device frames holds."""
    return int(np.ceil(blocksize / round(device_rate_hz / control_rate_hz)))


def feedback_fir(frequencies, F, *, device_rate_hz, rate, blocksize, f0, taps, reference="tonal", band_lo=None,
                 track_hz=0.0):
    """The loudspeakers' feedback into an acoustic reference's mic as FIRs at the control rate (1 x A): its FRFs
    `F` (F, A), measured at the device rate, through the controller's chain like H_p, each delayed by at least
    one block's control samples (:func:`block_samples`): the kernel removes it from a block's reference with the
    drives of the blocks before (a physical path through a stream takes at least one block anyway)."""
    chain = chain_response(frequencies, device_rate_hz, rate)[:, None, None]
    resp = F[:, None, :] * chain
    d = block_samples(device_rate_hz, rate, blocksize)
    if reference == "broadband":
        lo = frequencies[0] if band_lo is None else band_lo
        return broadband_fir(frequencies, resp, rate, band_lo=lo, taps=taps, min_delay=d)
    return tonal_fir(frequencies, resp, rate, f0=f0, taps=taps, min_delay=d, track_hz=track_hz)
