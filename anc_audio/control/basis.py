"""Whether the controller has anything to work from, watched by the main thread during a run.

The estimate e = G p + H_i u needs inner mics, and the drives u = W x need a reference. Three losses leave
the controller with nothing true to adapt on, and a loudspeaker driven from nothing (an acoustic reference's
dead mic, neutralised, is the loudspeakers' own feedback: x = -F u) can only grow: every inner mic dead or
stuck; the reference input dead or stuck; an internal reference's tone lost (its frequency at the edge of
where the loop may take it, or the tone at the inner mics far under its level when control started: the
primary switched off, the loop left with the loudspeakers' own sound, which adaptation then shrinks). On
each, control is held (:meth:`~anc_audio.control.controller.Controller.suspend`: the loudspeakers faded, W
kept) and the run says why; when the cause is gone it ramps in again. The holds are the summary's ``holds``.
"""

import numpy as np

from .._schema import ranges
from . import kernels
from .swap import DROPPED_KINDS

LOST_DB = 20.0  # an internal reference's tone this far under its level at the start of control: lost
EDGE = 1e-9  # rad per sample: the loop's frequency this close to a bound sits on it


class Basis:
    """Holds control while the controller has nothing to work from (see the module).

    Parameters
    ----------
    controller : Controller
    inputs : InputWatch
    """

    def __init__(self, controller, inputs):
        self.ctl, self.inputs = controller, inputs
        self.holds = []  # {time_s, until_s, why}
        self._tone0 = None  # an internal reference: the tone's power at the inner mics when control started

    def why(self):
        """(what is lost: 'inner', 'reference' or 'tone'; why, a line) when the controller has nothing to work
        from now, else None."""
        ctl, inputs = self.ctl, self.inputs
        n_i = ctl.counts[0]
        dead = [i for i in range(n_i) if inputs.kind(i) in DROPPED_KINDS]
        if dead and len(dead) == n_i:
            kinds = " or ".join(sorted({inputs.kind(i) for i in dead}))
            return "inner", (f"no inner mic works (inner {ranges(int(ctl.in_cols[i]) + 1 for i in dead)} {kinds}): "
                             "nothing estimates the scattered field")
        for i in range(n_i + ctl.counts[1], len(ctl.in_cols)):
            if inputs.kind(i) in DROPPED_KINDS:
                return "reference", (f"the reference (input {int(ctl.in_cols[i]) + 1}) is {inputs.kind(i)}: "
                                     "nothing to drive the loudspeakers from")
        if ctl.tracked:
            return self._tone_lost()
        return None

    def _tone_lost(self):
        ctl = self.ctl
        st, g = ctl.tracker.state, ctl.tracker.gains
        w = st[kernels.TR_OMEGA]
        if w <= g[3] + EDGE or w >= g[4] - EDGE:
            lo, hi = (x * ctl.rate_hz / (2 * np.pi) for x in g[3:5])
            return "tone", (f"the tracked tone left {lo:g}-{hi:g} Hz (the loop's frequency at its edge, "
                    f"{ctl.tracked_hz:.1f} Hz): the primary changed beyond control.track_hz")
        if not ctl.started:
            return None
        power = float(np.sum(ctl.tracker.lp[:, 2] ** 2 + ctl.tracker.lp[:, 3] ** 2))
        if self._tone0 is None:
            self._tone0 = power
            return None
        if power < self._tone0 * 10 ** (-LOST_DB / 10):
            drop = 10 * np.log10(self._tone0 / max(power, 1e-300))
            drop = f"{drop:.0f} dB" if drop < 100 else "more than 100 dB"
            return "tone", (f"the tracked tone at the inner mics is {drop} under its level when control started: "
                            "the primary stopped (or the tone is under the noise)")
        return None

    def update(self):
        """Main thread, after each poll of the input watch: hold or resume control; returns a line to say, or
        None."""
        ctl = self.ctl
        lost = self.why()
        t = round(ctl.block * ctl.block_s, 3)
        if lost is not None and ctl.suspended is None and ctl.mode not in ("diverged", "stopped"):
            kind, why = lost
            ctl.suspend(why)
            self.holds.append({"time_s": t, "until_s": None, "lost": kind, "why": why})
            return f"at {t:.1f} s control is held, the loudspeakers faded out: {why}"
        if lost is None and ctl.suspended is not None:
            ctl.resume()
            self.holds[-1]["until_s"] = t
            return f"at {t:.1f} s control ramps in again: {self.holds[-1]['why'].split(':')[0]} no longer"
        return None

    def during(self, a, b):
        """The holds that overlap the window [a, b) of seconds."""
        return [h for h in self.holds if h["time_s"] < b and (h["until_s"] is None or h["until_s"] > a)]

