"""The run's records (anc_audio.records): the trace that a long run merges in pairs, and the callback's
statistics from their histogram, against plain NumPy."""

from types import SimpleNamespace

import numpy as np
import pytest

from anc_audio import records
from anc_audio.control.slots import ADAPTING, FROZEN, LOG_E_POWER, LOG_FIELDS, LOG_MODE


def _controller(blocks, rows=1 << 20, block_s=0.01):
    log = np.zeros((rows, len(LOG_FIELDS)))
    cb = np.zeros(rows)
    ns = SimpleNamespace(block=0, block_s=block_s, log=log, callback_s=cb)

    def log_rows(a, b):
        idx = np.arange(a, b) % rows
        return log[idx], cb[idx]

    ns.log_rows = log_rows
    return ns


def test_a_full_trace_merges_neighbours_in_pairs_as_aligned_means(monkeypatch):
    """Fed in chunks of any size past a (shrunk) TRACE_ROWS, the trace is the means of aligned groups of its
    step's blocks, frozen blocks left out, whatever the chunks; the times rise."""
    monkeypatch.setattr(records, "TRACE_ROWS", 64)
    rng = np.random.default_rng(3)
    n = 1000
    ctl = _controller(n)
    level = rng.uniform(0, 1, n)
    mode = np.where(rng.uniform(size=n) < 0.1, FROZEN, ADAPTING)
    ctl.log[:n, LOG_E_POWER], ctl.log[:n, LOG_MODE] = level, mode
    ctl.callback_s[:n] = rng.uniform(0, 2e-3, n)
    rec = records.Records(ctl)
    while ctl.block < n:
        ctl.block = min(n, ctl.block + int(rng.integers(1, 40)))
        rec.drain()
    t, p = rec.trace()
    keep = mode != FROZEN
    bt, bp = (np.arange(n) * ctl.block_s)[keep], level[keep]
    step, rows = rec.step, len(t)
    assert step > 1 and rows <= 64 and rows == len(bt) // step
    assert np.allclose(p, bp[:rows * step].reshape(-1, step).mean(1))
    assert np.allclose(t, bt[:rows * step].reshape(-1, step).mean(1)) and np.all(np.diff(t) > 0)


def test_the_callbacks_statistics_from_the_histogram_match_numpy():
    rng = np.random.default_rng(4)
    n = 5000
    ctl = _controller(n)
    ctl.callback_s[:n] = rng.gamma(2.0, 2e-4, n)
    ctl.block = n
    rec = records.Records(ctl)
    rec.drain()
    mean, p99, top = rec.callback_ms()
    cb = ctl.callback_s[:n] * 1e3
    assert mean == pytest.approx(cb.mean()) and top == pytest.approx(cb.max())
    assert abs(p99 - np.percentile(cb, 99)) <= 1e3 * records.CALLBACK_BIN_S
