"""A run's records while it runs, in memory that does not grow with the run's length.

The block kernel writes its per-block log and its control-rate signals into rings a few minutes long
(:class:`~anc_audio.control.controller.Controller`). A few times a second the main thread drains the log's new
rows (:meth:`Records.drain`): into ``log.csv``, written a block at a time under a temporary name that replaces
it once the run is over (a run cut short leaves no half-written log behind its name); into the trace that
the convergence time and the figure read (each block's estimate level, at most TRACE_ROWS of them: past that,
neighbours merge in pairs, so that a day's run keeps the level every 0.17 s); and the callback's durations into
a histogram (their mean, p99 and maximum). The evaluation's window before control is kept out of the
recordings' ring (``Controller.retain``); the last one is still in it at the end.
"""

import os
import secrets

import numpy as np

from .control.slots import FROZEN, LOG_E_POWER, LOG_FIELDS, LOG_MODE

TRACE_ROWS = 1 << 19  # blocks' levels kept for the convergence time and the figure (8 MB), then merged in pairs
CALLBACK_BIN_S = 1e-5  # the callback histogram's resolution ...
CALLBACK_BINS = 100_000  # ... up to 1 s (a longer callback counts in the last bin; the maximum is kept apart)
# at most, per block in log.csv (the disk a run needs is checked first); the time to the microsecond (86400.000000)
CSV_ROW_BYTES = 16 * (len(LOG_FIELDS) + 4)
HEADER = "time_s," + ",".join(LOG_FIELDS) + ",callback_ms,inner_mismatch_db,outer_mismatch_db"


class Records:
    """Drains a running controller's log (see the module).

    Parameters
    ----------
    controller : Controller
    health : Health, optional
        For the log's mismatch columns: a block's row is written once the health has compared a window that
        ends after it (or at :meth:`finish`).
    folder : Path, optional
        Where log.csv goes (made if missing); None: no file, the trace and the statistics only.
    """

    def __init__(self, controller, health=None, folder=None):
        self.ctl, self.health = controller, health
        self.done = 0  # blocks drained
        self.lost = 0  # blocks the ring overwrote before they were drained (the main thread far behind)
        self.step = 1  # blocks per trace row (doubles each time the trace is full)
        self._t, self._p, self._n = [], [], 0  # the trace's chunks (time s, level) of blocks not frozen
        self._carry = None  # blocks (t, level) waiting for a whole row of `step`
        self.hist = np.zeros(CALLBACK_BINS, np.int64)
        self.callback_max_s, self.callback_sum_s = 0.0, 0.0
        self.folder, self.path, self._file, self._tmp = folder, None, None, None
        self.error = None  # (errno, text) of a write of log.csv that failed
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)
            self.path = folder / "log.csv"
            self._tmp = folder / f".log.tmp-{os.getpid()}-{secrets.token_hex(3)}.csv"
            self._file = open(self._tmp, "w")
            self._file.write(HEADER + "\n")

    # ------------------------------------------------------------ while it runs
    def drain(self, final=False):
        """Take the log's rows of the blocks run since the last call (the main thread)."""
        ctl = self.ctl
        stop = ctl.block
        if not final and self.health is not None and self.health.available:
            seen = self.health.history[-1][0] if self.health.history else 0.0
            # rows whose mismatch columns are known, but never half a ring behind (a health that compares
            # nothing for a while, its reference dead, must not cost the log its rows)
            stop = min(stop, max(int(seen / ctl.block_s), stop - ctl.log.shape[0] // 2))
        start = max(self.done, ctl.block - ctl.log.shape[0])  # what the ring still holds
        self.lost += start - self.done
        if stop <= start:
            self.done = max(self.done, start)
            return
        log, cb = ctl.log_rows(start, stop)
        t = np.arange(start, stop) * ctl.block_s
        self._callbacks(cb)
        keep = log[:, LOG_MODE] != FROZEN  # an estimate from an xrun's or a faulty input's samples says nothing
        self._trace(t[keep], log[keep, LOG_E_POWER])
        if self._file is not None:
            health = self.health.at(t) if self.health is not None else np.full((len(t), 2), np.nan)
            try:
                data = np.column_stack([t, log, cb * 1e3, health])
                np.savetxt(self._file, data, delimiter=",", fmt=["%.6f"] + ["%.6g"] * (data.shape[1] - 1))
            except OSError as exc:  # a full disk mid-run: the run goes on, its summary says so
                self.error = (exc.errno, exc.strerror or str(exc))
                self.discard()
        self.done = stop

    def _callbacks(self, cb):
        np.add.at(self.hist, np.minimum((cb / CALLBACK_BIN_S).astype(np.int64), CALLBACK_BINS - 1), 1)
        self.callback_sum_s += float(cb.sum())
        self.callback_max_s = max(self.callback_max_s, float(cb.max()))

    def _trace(self, t, p):
        """Blocks' (t, level) into the trace, `step` blocks a row (means); fewer left over wait in the carry."""
        if self._carry is not None:
            t, p = np.r_[self._carry[0], t], np.r_[self._carry[1], p]
        n = len(t) // self.step * self.step
        self._carry = (t[n:], p[n:]) if n < len(t) else None
        if n:
            self._t.append(t[:n].reshape(-1, self.step).mean(axis=1))
            self._p.append(p[:n].reshape(-1, self.step).mean(axis=1))
            self._n += n // self.step
        while self._n > TRACE_ROWS:  # full: neighbours merge in pairs
            t, p = np.concatenate(self._t), np.concatenate(self._p)
            m = len(t) // 2 * 2
            odd = (np.repeat(t[m:], self.step), np.repeat(p[m:], self.step))  # a row without a pair: its blocks
            self.step *= 2
            self._t, self._p = [0.5 * (t[:m:2] + t[1:m:2])], [0.5 * (p[:m:2] + p[1:m:2])]
            self._n = m // 2
            if len(odd[0]):
                rest = self._carry or (np.zeros(0), np.zeros(0))
                self._carry = (np.r_[odd[0], rest[0]], np.r_[odd[1], rest[1]])

    # ------------------------------------------------------------ at the end
    def trace(self):
        """(time s, level of e) of the blocks that adapted or could have (not frozen), `step` blocks a row."""
        if not self._t:
            return np.zeros(0), np.zeros(0)
        return np.concatenate(self._t), np.concatenate(self._p)

    def callback_ms(self):
        """The callback's mean, p99 and max (ms) over every block drained."""
        n = int(self.hist.sum())
        if not n:
            return 0.0, 0.0, 0.0
        p99 = (int(np.searchsorted(np.cumsum(self.hist), 0.99 * n)) + 1) * CALLBACK_BIN_S
        return 1e3 * self.callback_sum_s / n, 1e3 * min(p99, self.callback_max_s), 1e3 * self.callback_max_s

    def finish(self):
        """Drain what is left and put log.csv in place (under its temporary name until now); its path or None."""
        self.drain(final=True)
        if self._file is None:
            return None
        self._file.close()
        self._file = None
        os.replace(self._tmp, self.path)
        return self.path

    def discard(self):
        """Close and remove the temporary log (a run whose records cannot be written)."""
        if self._file is not None:
            self._file.close()
            self._file = None
        if self._tmp is not None:
            try:
                self._tmp.unlink()
            except OSError:
                pass
