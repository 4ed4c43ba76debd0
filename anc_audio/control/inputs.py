"""The input watch, main-thread side: every used input's faults named by channel and role (docs/design.md 8).

The block kernel (:func:`~anc_audio.control.kernels.process_block`, its
``_watch`` stage) keeps, per input it reads, the run of repeated samples,
where the current clipping began and last clipped, and since when every block
stayed below the input's floor, in device frames of audio time; a fault of an
inner mic or of the reference holds adaptation there, within the block. This
side turns that state into fault records with their onset in audio seconds
(so that a run faster than real time names them at the right time), sets the
floors from what the calibration says each input should read, and writes
the lines a user sees.

Kinds: ``clipping`` (a sample at or beyond ``controller.CLIP_LEVEL``),
``dead`` (the same sample repeated at zero for ``FLAT_S``, or every block for
``LOW_S`` more than DEAD_DB under the input's expected level) and ``stuck``
(the same nonzero sample repeated for ``FLAT_S``).
"""

import numpy as np

from .._schema import ranges
from . import kernels
from .evaluate import tone_indices

DEAD_DB = 30.0  # an input this far under its expected level, block after block, is dead
STUCK_MIN = 1e-6  # a flat input at or under this magnitude is dead (zero), above it stuck


def expected_gains(calibration, n_inner, band=None):
    """Mean square each mic should read per unit mean square of the primary's drive (or of the reference
    input, for a primary that anc-audio does not drive, or an acoustic reference), from the calibration's FRFs
    of the primary: at f0, or the mean over the calibration frequencies `band` (a broadband band, or several
    tones, which share the reference's power equally). Inner mics as with the body
    present; outer mics the smaller of the two stages (under control, what stays of the field at an outer mic is
    the incident one)."""
    idx = [calibration.f0_index] if band is None else band
    present, removed = (np.mean(np.abs(calibration.primary_per_reference(s, idx)) ** 2, axis=0)
                        for s in ("present", "removed"))
    out = present.copy()
    out[n_inner:] = np.minimum(present[n_inner:], removed[n_inner:])
    return out


class InputWatch:
    """Faults of the inputs a controller reads, as records: ``{time_s, channel, role, kind, until_s}``.

    Parameters
    ----------
    controller : Controller
    calibration : Calibration, optional
        For the expected levels (without it: no level check, flat and clipping only).
    """

    def __init__(self, controller, calibration=None):
        self.ctl = controller
        self.faults = []
        self._open = {}  # input -> (its record, its onset frame) while the fault lasts
        self._gains = None
        if calibration is not None:
            n_i = controller.counts[0]
            band = calibration.control_band()  # broadband; else the tones, each an equal share of the reference
            self._gains = expected_gains(calibration, n_i, tone_indices(calibration, controller) if band is None
                                         else band)
        self.floors_set = False

    def set_floors(self, x_power):
        """Floors from the reference's mean square `x_power` (the generated reference's or the reference
        input's): each mic's expected level DEAD_DB down; the reference input's own level DEAD_DB down."""
        ctl = self.ctl
        n_mics = sum(ctl.counts[:2])
        drive = x_power * (ctl.primary_level**2 if ctl.generated else 1.0)
        floor = ctl.watch.floor
        if self._gains is not None and len(self._gains) == n_mics:
            floor[:n_mics] = self._gains * drive * 10 ** (-DEAD_DB / 10)
        if not ctl.generated:
            floor[n_mics:] = x_power * 10 ** (-DEAD_DB / 10)
        self.floors_set = True

    def reference_power(self):
        """The reference's mean square over the last second recorded (None before a second is)."""
        n, pos = int(self.ctl.rate_hz), int(self.ctl.rec_pos[0])
        if pos < 2 * n:
            return None
        return float(np.mean(self.ctl.recorded(pos - n, pos)[2] ** 2))

    def _current(self, i, now):
        """(kind, onset frame) of input i's fault now, or None."""
        st, s = self.ctl.watch.inputs[i], self.ctl.settings
        if st[kernels.IN_CLIP_LAST] >= 0 and now - st[kernels.IN_CLIP_LAST] <= s.clip_gap_frames:
            return "clipping", st[kernels.IN_CLIP_FROM]
        if st[kernels.IN_FLAT] >= s.flat_frames:
            kind = "dead" if abs(st[kernels.IN_LAST]) <= STUCK_MIN else "stuck"
            return kind, now - st[kernels.IN_FLAT]
        if st[kernels.IN_LOW_FROM] >= 0 and now - st[kernels.IN_LOW_FROM] >= s.low_frames:
            return "dead", st[kernels.IN_LOW_FROM]
        return None

    def poll(self):
        """Look at the kernel's state (main thread, a few times a second): new faults recorded, ended ones
        closed; sets the floors once a second of the reference is recorded. Returns the new records."""
        ctl = self.ctl
        if not self.floors_set and self._gains is not None:
            power = self.reference_power()
            if power is not None and power > 0:
                self.set_floors(power)
        now = ctl.fs[kernels.DEVICE_INDEX]
        fs = ctl.fs_hz
        new = []
        for i in range(len(ctl.in_cols)):
            cur = self._current(i, now)
            rec, onset = self._open.get(i, (None, None))
            if rec is not None and (cur is None or cur[0] != rec["kind"]
                                    or (cur[0] == "clipping" and cur[1] != onset)):  # ended, or another began
                st = ctl.watch.inputs[i]
                ended = st[kernels.IN_CLIP_LAST] if rec["kind"] == "clipping" else st[kernels.IN_OK_FROM]
                ended = now if ended < 0 else ended
                rec["until_s"] = round(float(ended) / fs, 3)
                del self._open[i]
                rec = None
            if cur is not None and rec is None:
                role, channel = self.role(i)
                rec = {"time_s": round(float(cur[1]) / fs, 3), "channel": channel, "role": role, "kind": cur[0],
                       "until_s": None}
                self._open[i] = (rec, cur[1])
                self.faults.append(rec)
                new.append(rec)
        return new

    def role(self, i):
        """(role, 1-based device channel) of input i."""
        name = self.ctl.input_name(i)
        return name.split()[0], int(self.ctl.in_cols[i]) + 1

    def faulty(self):
        """Positions (in the controller's inputs) of the inputs with a fault now."""
        return sorted(self._open)

    def kind(self, i):
        """The kind of input i's fault now (None: it has none)."""
        return self._open[i][0]["kind"] if i in self._open else None

    def active(self):
        """The faults now, as "inner 9 dead" (sorted by input)."""
        return [f"{self.ctl.input_name(i)} {rec['kind']}" for i, (rec, _) in sorted(self._open.items())]


def fault_lines(faults, until=True):
    """The fault records as lines, the inputs of one kind, onset and end on one line: "inner 1-18, outer 19-34
    clipping from 35.01 s to the end"."""
    groups = {}
    for f in faults:
        key = (f["kind"], f["time_s"], f["until_s"] if until else None)
        groups.setdefault(key, {}).setdefault(f["role"], []).append(f["channel"])
    out = []
    for (kind, start, end), roles in sorted(groups.items(), key=lambda g: (g[0][1], g[0][0])):
        who = ", ".join(role if role == "reference" else f"{role} {ranges(ch)}" for role, ch in roles.items())
        line = f"{who} {kind} from {start:.2f} s"
        if until:
            line += " to the end" if end is None else f" until {end:.2f} s"
        out.append(line)
    return out
