"""A simulated rig's acoustic paths: from the scene's transfer matrices to FIRs at the internal rate.

:class:`PathDesign` adds what the rig puts around the acoustics (loudspeaker
band-pass and gains, the part of the converter latency that the resampling
does not make, a plane wave's lead so that it arrives after t = 0), fits
causal FIRs (:func:`~anc_audio.dsp.fir.fit_fir`), and lays them out as
:class:`Paths`, for one matrix product per block in the simulator. Every
source's field is fitted as incident plus scattered, each on its own: the
scattered part, often much weaker, is then as accurate relative to itself as
the incident one (as a difference of two fits it was 10 % wrong for a small
sphere at 40 Hz).
"""

from dataclasses import dataclass

import numpy as np

from ..dsp.fir import fit_fir, frf_to_fir
from ..errors import SceneError

# Full-scale amplitude of the primary's drive that gives the rig's level_pa at the body centre.
PRIMARY_DRIVE = 0.5
# The internal rate is at least this many times the top of the scene's frequency grid.
INTERNAL_OVERSAMPLING = 4.0
# Length of every simulated path after its bulk delay, and how much of it precedes the direct sound. A scene whose
# paths this does not hold to PATH_ERROR (their largest error over the band, relative to each path's largest
# response) gets paths twice as long, until they do or reach 1 / the frequency step (what its grid resolves): a
# wall's reflection arrives long after the direct sound, a porous lining's rings (its reflection's phase is
# about constant, as a half-order integrator's), a closed box's resonance decays; the bundled rigs of before
# walls fit within 2 % in 30 ms.
PATH_S = 0.03
PATH_ERROR = 0.03
LEAD_S = 0.002
# Extra delay that makes the temperature interpolation causal (seconds); it is taken out again.
_INTERP_LEAD_S = 0.02

def internal_factor(rate_hz, top_hz, step_hz):
    """Largest whole decimation factor whose rate is a multiple of `step_hz` and >= 4 `top_hz`."""
    for d in range(int(rate_hz // (INTERNAL_OVERSAMPLING * top_hz)), 0, -1):
        ratio = rate_hz / d / step_hz
        if abs(ratio - round(ratio)) < 1e-9:
            return d
    raise SceneError(f"no internal rate below {rate_hz:g} Hz is a multiple of the frequency step {step_hz:g} Hz "
                     f"and at least {INTERNAL_OVERSAMPLING:g} x {top_hz:g} Hz: change scene.frequency_step_hz")


def loudspeaker_response(frequencies, band_hz, driver=None):
    """Second-order high-pass and low-pass (Q = 1/sqrt 2) at the corners `band_hz`: complex (F,). With a
    `driver` (rig.Driver: a closed box's resonance and Q), its high-pass is the driver's instead."""
    s = 2j * np.pi * np.asarray(frequencies, float)
    wl, wh = 2 * np.pi * band_hz[0], 2 * np.pi * band_hz[1]
    q = q_low = 1 / np.sqrt(2)
    if driver is not None:
        wl, q_low = 2 * np.pi * driver.resonance_hz, driver.q
    hp = s**2 / (s**2 + s * wl / q_low + wl**2)
    lp = wh**2 / (s**2 + s * wh / q + wh**2)
    return hp * lp


def loudspeaker_distortion(drive, thd):
    """A loudspeaker's harmonic distortion, memoryless, on its drive (full scale 1): y = x + 2 thd x^2 -
    4 thd x^3, so that a full-scale sine's 2nd and 3rd harmonics are each `thd` of it and, as a driver's,
    fall with the drive (at amplitude a: thd a and thd a^2 of the fundamental), which it compresses by
    3 thd a^2. Returns a new array of the drive's dtype."""
    x = np.asarray(drive)
    return (x + thd * x * x * (2.0 - 4.0 * x)).astype(x.dtype, copy=False)


@dataclass(frozen=True)
class Paths:
    """The acoustic FIRs at the internal rate, laid out for one matrix product per block.

    Every actuator path shares one bulk delay (``actuator_offset`` samples) and
    ``actuator_length`` taps; row ``j A + s`` of ``actuators`` holds tap
    ``actuator_length - 1 - j`` of actuator s for every mic, so that a sliding
    window over the time-major drive history multiplies it. ``primary`` holds
    the incident then the scattered primary field the same way (L x 2 mics).
    """

    actuators: np.ndarray  # (L_a A) x mics, float32
    primary: np.ndarray  # L_p x (2 mics), float32
    actuator_offset: int
    actuator_length: int
    primary_offset: int
    primary_length: int
    actuator_fir: object  # Fir, mics x 2 actuators: incident then scattered field, as designed
    primary_fir: object  # Fir, mics x 2: incident and scattered primary field

    @property
    def history(self):
        """Low-rate samples of drive history that one block needs besides its own."""
        return max(self.actuator_offset + self.actuator_length, self.primary_offset + self.primary_length) - 1


def _reversed_taps(fir, cols):
    """Common bulk delay of the paths in `cols`, and their taps (mics x sources x L) with it taken out."""
    delay = fir.delay[:, cols]
    offset = int(delay.min())
    rel = delay - offset
    n = fir.taps.shape[-1]
    full = np.zeros(delay.shape + (int(rel.max()) + n,))
    for r, s in np.ndindex(delay.shape):
        full[r, s, rel[r, s]:rel[r, s] + n] = fir.taps[r, cols[s]]
    return offset, full[:, :, ::-1]


class PathDesign:
    """Designs the paths of a simulated rig.

    Parameters
    ----------
    spec : SceneSpec
    transfer : Transfer
        The scene at its nominal temperature and body position.
    scene : Scene
        The rig's scene settings (loudspeakers, band, density).
    internal_rate_hz : float
    rest_s : float
        Converter latency that the resampling filters do not make.
    loudspeaker_gain : ndarray (A + 1,)
        Actuators, then the primary.
    """

    def __init__(self, spec, transfer, scene, internal_rate_hz, rest_s, loudspeaker_gain):
        self.spec, self.transfer, self.scene = spec, transfer, scene
        self.frequencies = transfer.frequencies
        self.internal_rate_hz, self.rest_s = internal_rate_hz, rest_s
        self.loudspeaker_gain = loudspeaker_gain
        self.actuators = len(loudspeaker_gain) - 1
        self._interp = None

    def arrival_s(self, ratio=1.0):
        """Direct-sound delay of every path (mics x sources), the plane wave's lead included."""
        c = self.spec.speed_of_sound
        rec = np.asarray(self.spec.receivers)
        arr = np.stack([s.free_delay_s(rec, c) for s in self.spec.sources], axis=1) * ratio
        return arr + self.plane_wave_delay_s()[None, :]

    def plane_wave_delay_s(self):
        """Delay that puts a plane wave's arrival at every mic after t = 0 (0 for point sources)."""
        c = self.spec.speed_of_sound
        rec = np.asarray(self.spec.receivers)
        out = np.zeros(len(self.spec.sources))
        for i, s in enumerate(self.spec.sources):
            if s.kind == "plane_wave":
                out[i] = max(0.0, float(np.max(-s.free_delay_s(rec, c)))) + 1e-3
        return out

    def design(self, present, removed, ratio=1.0):
        """Paths for the body present and removed from transfer matrices (F x mics x sources)."""
        sc = self.scene
        f = self.frequencies
        A = self.actuators
        qdot_fs = sc.loudspeaker_pa_at_1m * 4 * np.pi / sc.density  # volume acceleration at full scale
        scale = self.loudspeaker_gain * np.r_[np.full(A, qdot_fs), 1.0 / PRIMARY_DRIVE]
        chain = loudspeaker_response(f, sc.loudspeaker_band_hz, sc.loudspeaker)[:, None] * scale[None, :]
        chain = chain * np.exp(-2j * np.pi * f[:, None] * (self.rest_s + self.plane_wave_delay_s()[None, :]))
        arrival = self.arrival_s(ratio) + self.rest_s

        longest = int(round(self.internal_rate_hz / (f[1] - f[0])))

        def design(response, cols):
            taps = int(np.ceil(PATH_S * self.internal_rate_hz))
            while True:
                fir = fit_fir(f, response * chain[:, None, cols], self.internal_rate_hz, arrival_s=arrival[:, cols],
                              band_hz=sc.band_hz[1], taps=taps, lead_s=LEAD_S, relative=True)
                if fir.error.max() <= PATH_ERROR or taps >= longest:
                    return fir
                taps = min(2 * taps, longest)

        # every source's field as incident + scattered, each fitted on its own: the scattered part,
        # often much weaker, is then as accurate relative to itself as the incident one
        acts = design(np.concatenate([removed[:, :, :A], present[:, :, :A] - removed[:, :, :A]], axis=2),
                      np.r_[0:A, 0:A])
        prim = design(np.concatenate([removed[:, :, A:], present[:, :, A:] - removed[:, :, A:]], axis=2), [A, A])
        primary_offset, primary = _reversed_taps(prim, [0, 1])
        offset, both = _reversed_taps(acts, np.arange(2 * A))
        R, _, L = both.shape
        designs = []
        for scattered in (1.0, 0.0):
            act = both[:, :A] + scattered * both[:, A:]
            taps = np.concatenate([primary[:, 0], primary[:, 1] * scattered], axis=0)
            designs.append(Paths(
                actuators=np.ascontiguousarray(act.transpose(2, 1, 0).reshape(L * A, R), np.float32),
                primary=np.ascontiguousarray(taps.T, np.float32), actuator_offset=offset, actuator_length=L,
                primary_offset=primary_offset, primary_length=primary.shape[-1], actuator_fir=acts,
                primary_fir=prim))
        return tuple(designs)

    def warped(self, ratio):
        """Transfer matrices at the speed of sound c0 / ratio: T'(f) = T(f ratio) (Helmholtz scaling)."""
        if self._interp is None:
            lead = np.exp(-2j * np.pi * self.frequencies * _INTERP_LEAD_S)[:, None, None]
            arrival = self.arrival_s()
            arrival = np.concatenate([arrival, arrival], axis=1) + _INTERP_LEAD_S
            both = np.concatenate([self.transfer.present, self.transfer.removed], axis=2)
            pw = np.exp(-2j * np.pi * self.frequencies[:, None] * self.plane_wave_delay_s()[None, :])
            both = both * np.concatenate([pw, pw], axis=1)[:, None, :]
            self._interp = frf_to_fir(self.frequencies, both * lead, self.internal_rate_hz, arrival,
                                          band_hi=self.scene.band_hz[1])
        f = self.frequencies * ratio
        both = self._interp.response(f) * np.exp(2j * np.pi * f * _INTERP_LEAD_S)[:, None, None]
        pw = np.exp(2j * np.pi * f[:, None] * self.plane_wave_delay_s()[None, :])
        both = both * np.concatenate([pw, pw], axis=1)[:, None, :]
        S = len(self.spec.sources)
        return both[:, :, :S], both[:, :, S:]

