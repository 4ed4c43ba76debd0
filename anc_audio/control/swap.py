"""Dead inner mics dropped during a run, control going on (docs/design.md section 8).

When inner mics die (dead or stuck: not a passing clipping), G is identified
again without them from the calibration's stored stage FRFs
(:func:`anc_audio.calibration.paths.without`: the code of `identify` on the
remaining mics; no raw recording needed), in a worker thread, and the
controller's paths are swapped between two blocks
(:meth:`~anc_audio.control.controller.Controller.swap_paths`). Until then
the dead mic's fault holds adaptation (the input watch); after, it is out
of the estimate and adaptation goes on. A mic that comes back is taken in
again the same way. A dead outer mic needs nothing: the estimate e = G p +
H_i u reads no outer mic, so control at its place goes on; only the measured
evaluation loses it.
"""

import threading

from .controller import paths as controller_paths

DROPPED_KINDS = ("dead", "stuck")


class DeadMics:
    """Keeps the controller's G identified on the inner mics that work.

    Parameters
    ----------
    controller : Controller
    calibration : Calibration
    """

    def __init__(self, controller, calibration):
        self.ctl, self.cal = controller, calibration
        self.dropped = frozenset()  # inner positions left out of G now
        self.changes = []  # the JSON's path_changes
        self._job = None

    @property
    def busy(self):
        """The event a job sets when its paths are ready (None when no job runs)."""
        return None if self._job is None else self._job[1]

    def update(self, inputs):
        """From the main thread, after each poll of the InputWatch `inputs`: start identifying G without the
        inner mics dead now when that set changed; swap the paths in when a job is done. Returns True when
        it swapped."""
        if self._job is not None:
            wanted, done, result = self._job
            if not done.is_set():
                return False
            self._job = None
            if "error" in result:
                raise result["error"]
            self._swap(wanted, result["paths"])
            return True
        n_i = self.ctl.counts[0]
        dead = frozenset(i for i in inputs.faulty() if i < n_i and inputs.kind(i) in DROPPED_KINDS)
        if len(dead) == n_i:  # no inner mic left: nothing to identify G on; control is held (control/basis.py)
            return False
        if dead != self.dropped:
            self._start(dead)
        return False

    def _start(self, wanted):
        done, result = threading.Event(), {}

        def work():
            from ..calibration.paths import without

            try:
                firs = without(self.cal, sorted(wanted)) if wanted else self.cal.firs
                result["paths"] = controller_paths(self.cal, firs)
            except Exception as exc:  # noqa: BLE001 - handed to the main thread, which raises it
                result["error"] = exc
            done.set()

        self._job = (wanted, done, result)
        threading.Thread(target=work, name="anc-audio-identify", daemon=True).start()

    def _swap(self, wanted, paths):
        released = sorted(wanted - self.dropped)
        self.ctl.swap_paths(paths, released=released)
        for i in sorted(self.dropped - wanted):  # back in G: its faults hold adaptation again
            self.ctl.watch.freeze[i] = 1
        self.dropped = wanted
        self.changes.append({"time_s": round(self.ctl.block * self.ctl.block_s, 3),
                             "dropped_inner": [int(self.ctl.in_cols[i]) + 1 for i in sorted(wanted)],
                             "dropped_outer": []})
