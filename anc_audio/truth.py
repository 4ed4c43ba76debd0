"""What only a simulation knows during a run: the true residual of the scattered field at the outer mics
(the primary's scattered field plus the loudspeakers' total field) in the evaluation's windows, which the
run's truth reductions read (the simulator's truth taps, pulled by the main thread as the run goes)."""

import numpy as np

from .control.evaluate import band_amplitude, energy_db, lock_in


class Truth:
    """The simulator's true residual (scattered + actuators) at the outer mics, per window: its lock-in at
    f0 (several tones: at each), or its amplitude in the band (the square root of its power there). With
    `same_window` (a tone that may move: an internal reference), the levels are those of the last window, the
    primary's scattered field alone (what it would be without control) and the residual, both in the band."""

    def __init__(self, sim, windows, f0, band_hz=None, same_window=False):
        self.sim, self.windows, self.f0, self.band_hz = sim, windows, f0, band_hz
        self.same_window = same_window
        self.n0 = sim.samples
        self.n_i = len(sim.rig.channels.inner)
        self.parts = {w: [] for w in range(len(windows))}
        sim.record_truth()

    def pull(self):
        """Keep the parts of the new truth blocks that fall in the windows (only those are copied: the
        callback waits for the GIL while this runs)."""
        fs, mics = self.sim.rate_hz, self.sim.mics
        for start, block in self.sim.truth_chunks():
            start -= self.n0
            for w, (a, b) in enumerate(self.windows):
                lo, hi = max(int(a * fs) - start, 0), min(int(b * fs) - start, len(block))
                if hi > lo:
                    part = block[lo:hi]
                    scat = part[:, mics:2 * mics]
                    resid = scat + part[:, 2 * mics:]  # scattered + actuators
                    self.parts[w].append((start + lo, resid[:, self.n_i:], scat[:, self.n_i:]))

    def primary_drop_db(self):
        """How far the primary's scattered field alone (the field control works on) fell from the window
        before control to the last one, dB (positive: it fell), as the truth reads it (in the band, or at the
        tones); None where a window holds nothing."""
        fs = self.sim.rate_hz

        def energy(w):
            parts = self.parts[w]
            if not parts:
                return None
            scat = np.concatenate([p[2] for p in parts])
            if self.band_hz is not None:
                return float(np.sum(band_amplitude(scat, fs, self.band_hz) ** 2))
            return float(sum(np.sum(np.abs(lock_in(scat, f, fs, start=0, stop=len(scat), origin=parts[0][0])) ** 2)
                             for f in self.f0))

        a, b = energy(0), energy(len(self.windows) - 1)
        return None if a is None or b is None else float(energy_db(a, b))

    def levels(self):
        out = []
        fs = self.sim.rate_hz
        if self.same_window:
            last = self.parts[len(self.windows) - 1]
            if not last:
                return None
            return tuple(band_amplitude(np.concatenate([p[i] for p in last]), fs, self.band_hz) for i in (2, 1))
        for w in range(len(self.windows)):
            if not self.parts[w]:
                return None
            origin = self.parts[w][0][0]
            sig = np.concatenate([p for _, p, _ in self.parts[w]])
            if self.band_hz is None and len(self.f0) > 1:  # several tones: a lock-in at each (tones x mics)
                out.append(np.stack([lock_in(sig, f, fs, start=0, stop=len(sig), origin=origin) for f in self.f0]))
            elif self.band_hz is None:
                out.append(lock_in(sig, self.f0[0], fs, start=0, stop=len(sig), origin=origin))
            else:
                out.append(band_amplitude(sig, fs, self.band_hz))
        return tuple(out)
