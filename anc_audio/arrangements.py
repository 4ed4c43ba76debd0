"""Random test arrangements: simulated rigs of other shapes, counts and tones than the bundled ones.

For checking that what ``study`` predicts is what ``calibrate`` and ``run`` deliver on arrangements
nobody tuned for: a sphere or a rotated box, 8-40 inner mics near it, 6-30 loudspeakers around it,
6-30 outer (error) mics farther out, a point or plane-wave primary, a tone of 150-400 Hz on the
calibration grid. Every transducer is at a drawn distance from the body's surface along a drawn
direction (the body's own distance function, so a box's faces and corners alike), and the rig is the
plain data of a rig file, short sweeps for speed.
"""

import numpy as np

from .geometry import Body

INNER_M = (0.05, 0.15)  # distance from the surface, metres
LOUDSPEAKERS_M = (0.25, 0.6)
OUTER_M = (1.0, 2.0)
COUNTS = {"inner": (8, 40), "actuators": (6, 30), "outer": (6, 30)}
FREQUENCY_HZ = (150, 400)
# lab traits (lab=True): the converters and the room a real interface brings
RATES_HZ = {44100: (1050, 1225), 48000: (1000, 1200), 96000: (1000, 1200)}  # device rate: control rates dividing it
BLOCK_DIVISORS = (75, 100, 150)  # a block of rate / this many frames: 441, 588, 640 ... (no power of two)
LATENCY_S = (0.003, 0.008)  # at least the simulator's resampling delay (2.2-2.5 ms)
BACKGROUND_DB_SPL = (30.0, 45.0)
MIC_SELF_DB_SPL = (20.0, 30.0)
GAIN_SPREAD_DB = (0.0, 3.0)
BOX_BAND_HZ = 150.0  # a lab box's scene (and calibration) band: the tone +- this


def random_rig(seed, shape=None, counts=None, lab=False):
    """The plain data of a simulated rig drawn from `seed` (see the module).

    Parameters
    ----------
    seed : int
    shape : {'sphere', 'box'}, optional
        Default: drawn.
    counts : dict, optional
        ``{'inner': N_i, 'actuators': A, 'outer': M_o}`` instead of drawn ones (any of them).
    lab : bool
        Also draw what an interface and a room bring: the device rate (44.1, 48 or 96 kHz) and a control rate
        that divides it, a block that is not a power of two, the converters' latency, background noise
        (30-45 dB SPL), the mics' self-noise and the gains' spread (drawn after the rest: the same seed
        gives the same arrangement either way); the calibration's own default sweeps, and for a box a band
        of the tone +- BOX_BAND_HZ (its BEM).
    """
    rng = np.random.default_rng(seed)
    shape = shape or str(rng.choice(["sphere", "box"]))
    if shape == "sphere":
        radius = float(rng.uniform(0.2, 0.5))
        body, spec = Body("sphere", (2 * radius,) * 3), {"shape": "sphere", "radius": round(radius, 3)}
    else:
        size = [round(float(s), 3) for s in rng.uniform(0.3, 1.0, 3)]
        rot = [round(float(a), 1) for a in rng.uniform(-180, 180, 3)]
        body, spec = Body("box", tuple(size), rotation_deg=tuple(rot)), {"shape": "box", "size": size,
                                                                          "rotation_deg": rot}
    n = {k: int(rng.integers(lo, hi + 1)) for k, (lo, hi) in COUNTS.items()}
    n.update(counts or {})
    positions = {group: _around(body, rng, n[group], span)
                 for group, span in (("inner", INNER_M), ("actuators", LOUDSPEAKERS_M), ("outer", OUTER_M))}
    if rng.uniform() < 0.5:
        d = _unit(rng, 1)[0] * rng.uniform(3.0, 6.0)
        primary = {"point": [round(float(v), 3) for v in d], "level_pa": 1.0}
    else:
        primary = {"plane_wave": {"from_azimuth_deg": round(float(rng.uniform(-180, 180)), 1),
                                  "from_elevation_deg": round(float(rng.uniform(-60, 60)), 1)}, "level_pa": 1.0}
    f0 = 10.0 * round(rng.uniform(*FREQUENCY_HZ) / 10.0)
    n_i, a, m_o = n["inner"], n["actuators"], n["outer"]
    d = {
        "name": f"random-{shape}-{seed}",
        "description": f"a random {shape}: {n_i} inner mics, {a} loudspeakers, {m_o} outer mics, {f0:g} Hz",
        "backend": "sim",
        "device": {"samplerate_hz": 48000, "blocksize": 256},
        "channels": {"inner": [f"1-{n_i}"], "outer": [f"{n_i + 1}-{n_i + m_o}"], "reference": n_i + m_o + 1,
                     "actuators": [f"1-{a}"], "primary": a + 1},
        "control": {"frequency_hz": f0, "rate_hz": 1200},
        "calibration": {"sweep_s": 1.0, "tail_s": 0.3},
        "scene": {"body": spec, "inner": positions["inner"], "actuators": positions["actuators"],
                  "outer": positions["outer"], "primary": primary},
    }
    if lab:  # default calibration (2 s sweeps), as a lab would measure
        del d["calibration"]
        if shape == "box":  # the BEM over a band around the tone (over 40-600 Hz: 50 min for a 1 m box here)
            d["scene"]["band_hz"] = [max(40.0, f0 - BOX_BAND_HZ), f0 + BOX_BAND_HZ]
        rate = int(rng.choice(list(RATES_HZ)))
        d["device"] = {"samplerate_hz": rate, "blocksize": rate // int(rng.choice(BLOCK_DIVISORS))}
        d["control"]["rate_hz"] = int(rng.choice(RATES_HZ[rate]))
        d["scene"].update({
            "latency_s": round(float(rng.uniform(*LATENCY_S)), 4),
            "noise": {"background_db_spl": round(float(rng.uniform(*BACKGROUND_DB_SPL)), 1),
                      "mic_self_db_spl": round(float(rng.uniform(*MIC_SELF_DB_SPL)), 1)},
            "gain_spread_db": round(float(rng.uniform(*GAIN_SPREAD_DB)), 2)})
        d["description"] += (f"; {rate / 1000:g} kHz, {d['device']['blocksize']}-frame blocks, control "
                             f"{d['control']['rate_hz']} Hz, latency {1e3 * d['scene']['latency_s']:.1f} ms, "
                             f"background {d['scene']['noise']['background_db_spl']:g} dB SPL")
    return d


def _unit(rng, count):
    v = rng.standard_normal((count, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _around(body, rng, count, span):
    """`count` points each at a distance drawn from `span` off the body's surface, on drawn directions."""
    out = []
    for d, want in zip(_unit(rng, count), rng.uniform(*span, count)):
        lo, hi = 0.0, 10.0  # along the ray from the centre: the surface distance grows with the radius
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if body.distance((np.asarray(body.center) + mid * d)[None])[0] < want:
                lo = mid
            else:
                hi = mid
        out.append([round(float(v), 4) for v in np.asarray(body.center) + hi * d])
    return out
