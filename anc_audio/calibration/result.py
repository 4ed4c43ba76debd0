"""What a calibration found: the identified paths, with the stages they come from (the type that
:func:`~anc_audio.calibration.paths.from_stages` builds and :mod:`~anc_audio.calibration.store` keeps)."""

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import fit


@dataclass
class Calibration:
    """G, H_i, H_p identified from the two stages, with how good they are.

    Attributes
    ----------
    frequencies : ndarray (F,)
    G : ndarray (F, M_o, N_i)
    H_i, H_p, H : ndarray (F, M_o, A), (F, N_i, A), (F, M_o, A); H = G H_p + H_i
    lam, lam_relative, condition : ndarray (F,)
    firs : dict of Fir
        'G', 'H_i', 'H_p' at the control rate.
    """

    rig: dict
    stages: dict
    lam_method: object
    frequencies: np.ndarray
    G: np.ndarray
    H_i: np.ndarray
    H_p: np.ndarray
    H: np.ndarray
    lam: np.ndarray
    lam_relative: np.ndarray
    condition: np.ndarray
    firs: dict
    estimation_error: float
    estimation_error_unregularized: float
    lambda_curve: np.ndarray
    snr_db_min: float
    notes: list = field(default_factory=list)
    temperature_c: float = None  # the air's while the stages were measured (None: not known)
    measured_with: dict = None  # the backend and device it was measured through (store.measured_with)
    folder: Path = None  # where it is stored (None: not read from a folder)
    measured: dict = None  # A-B-A: the stages as measured (``stages`` are then those formed against the drift)
    drift: object = None  # A-B-A: what the repeated stage says (calibration.drift.Drift), else None
    separation: dict = None  # how the scattered field was separated (calibration.separation.summary), or None

    @property
    def measured_stages(self):
        """The stages as measured: A-B-A's three, else ``stages``."""
        return self.measured or self.stages

    @property
    def f0_index(self):
        return int(np.argmin(np.abs(self.frequencies - self.rig["control"]["frequency_hz"])))

    @property
    def measurement_seconds(self):
        return float(sum(s.measurement_seconds for s in self.measured_stages.values()))

    @property
    def wall_seconds(self):
        return float(sum(s.wall_seconds for s in self.measured_stages.values()))

    def scattered_primary(self):
        """Measured and estimated scattered field of the primary at the outer mics at f0: (s, G p)."""
        n_i = self.G.shape[2]
        i = self.f0_index
        pres, rem = self.stages["present"].frf[i], self.stages["removed"].frf[i]
        s = pres[n_i:, -1] - rem[n_i:, -1]
        return s, self.G[i] @ pres[:n_i, -1]

    def primary_per_reference(self, stage, indices):
        """The primary's column of `stage`'s FRFs (F x mics) at the frequencies `indices` per unit of the
        reference input: as measured where the primary was measured against the reference input (it has no
        output); for an acoustic reference whose primary was swept through its output, over the reference mic's
        response to it with the body present (what that mic reads during a run, its feedback removed)."""
        frf = self.stages[stage].frf[indices][:, :, -1]
        ref = self.stages["present"].reference_frf
        if ref is None or self.rig["channels"].get("primary") is None:
            return frf
        return frf / ref[indices][:, -1:]

    def fir_errors(self, indices=None):
        """||FIR(f) - target(f)|| / ||target(f)|| of G, H_i and H_p at the control rate (Frobenius), at f0
        or the median over the calibration frequencies `indices`."""
        idx = [self.f0_index] if indices is None else indices
        f = self.frequencies[idx]
        d = self.rig["device"]["samplerate_hz"], self.rig["control"]["rate_hz"]
        chain = fit.chain_response(f, *d)[:, None, None]
        out = {}
        for k, ref in (("G", self.G[idx]), ("H_i", self.H_i[idx] * chain), ("H_p", self.H_p[idx] * chain)):
            err = np.linalg.norm(self.firs[k].response(f) - ref, axis=(1, 2)) / np.linalg.norm(ref, axis=(1, 2))
            out[k] = float(np.median(err))
        return out

    def control_band(self):
        """Indices of the calibration frequencies that broadband control fits (None for tonal control)."""
        ctl = self.rig["control"]
        if ctl.get("reference", "tonal") != "broadband":
            return None
        return np.flatnonzero(fit.in_pass_band(self.frequencies, ctl["rate_hz"], self.rig["calibration"]["band_hz"][0]))

    def fitted_band(self):
        """Indices of the calibration frequencies the FIRs are fitted over beyond f0: the broadband control band,
        or the band a tone may move in (f0 +- control.track_hz); None for a tone at f0 (or at its tones)."""
        band = self.control_band()
        track = self.rig["control"].get("track_hz", 0.0)
        if band is None and track:
            f0 = self.rig["control"]["frequency_hz"]
            band = np.flatnonzero(np.abs(self.frequencies - f0) <= track + 1e-9)
        return band

    def summary(self):
        """The JSON summary of `anc-audio calibrate` and `identify`."""
        i = self.f0_index
        return {"name": self.rig["name"], "frequency_hz": float(self.frequencies[i]),
                "estimation_error": self.estimation_error,
                "estimation_error_unregularized": self.estimation_error_unregularized,
                "lambda": {"method": self.lam_method, "absolute": float(self.lam[i]),
                           "relative": float(self.lam_relative[i]), "condition_T_in": float(self.condition[i])},
                "snr_db_min": self.snr_db_min,
                "round_trip_s": float(self.stages["present"].round_trip_s),
                "measurement_seconds": round(self.measurement_seconds, 3),
                "wall_seconds": round(self.wall_seconds, 3),
                "fir_error_at_f0": self.fir_errors(),
                **({} if self.fitted_band() is None else
                   {"fir_error_band_median": self.fir_errors(self.fitted_band())}),
                "temperature_c": self.temperature_c, "stages": list(self.measured_stages),
                "drift": None if self.drift is None else self.drift.summary(), "notes": list(self.notes),
                **self._separation()}

    def _separation(self):
        """The summary's ``separation`` ({method, band_hz}: removal where not known) and, for an in-situ one on
        the simulator, its truth's two estimation errors beside ``estimation_error``."""
        sep = dict(self.separation or {"method": "removal", "band_hz": list(self.rig["calibration"]["band_hz"])})
        truth = {k: sep.pop(k) for k in ("estimation_error_in_situ", "estimation_error_removal") if k in sep}
        return {"separation": sep, **truth}
