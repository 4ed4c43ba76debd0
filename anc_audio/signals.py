"""SIGINT (Ctrl+C) and SIGTERM: as requests to fade out while a stream runs (:class:`Interrupts`), held while a
result is being written (:class:`Held`), the exception that ends the program after either
(:class:`Interrupted`), and SIGTERM as Ctrl+C everywhere else in a command (:class:`TermAsInterrupt`).

Python takes signals only in the main thread; elsewhere these classes do nothing.
"""

import signal
import threading

SIGNALS = ("SIGINT", "SIGTERM")


class Interrupted(KeyboardInterrupt):
    """Ctrl+C or SIGTERM ended the command after what it had to finish (a fade-out, a write); `signum` says
    which (the command line exits with 128 + it)."""

    def __init__(self, signum, note=None):
        super().__init__(signum)
        self.signum, self.note = signum, note


class _Handlers:
    """Installs one handler for SIGINT and SIGTERM in the main thread and puts the old ones back."""

    def __init__(self):
        self.signum = None
        self._old = {}

    @property
    def requested(self):
        return self.signum is not None

    def _install(self):
        if self._old or threading.current_thread() is not threading.main_thread():
            return
        for name in SIGNALS:
            num = getattr(signal, name)
            self._old[num] = signal.signal(num, self._handler)

    def _adopt(self, old):
        """Take over from another's handlers (`old`: what to put back in the end)."""
        if not self._old:
            self._old = dict(old)
            for num in self._old:
                signal.signal(num, self._handler)

    def _restore(self):
        for num, old in self._old.items():
            signal.signal(num, old)
        self._old.clear()

    def _handler(self, signum, frame):
        if self.signum is not None:  # a second signal: the user means it, at once
            raise KeyboardInterrupt
        self.signum = signum


class Interrupts(_Handlers):
    """Ctrl+C (SIGINT) and SIGTERM while a stream runs, as requests to fade out and stop.

    The first signal sets :attr:`signum` and leaves the stream running, so that the loudspeakers can be
    faded to zero before it closes (a stream closed mid-signal is a click); a second one raises
    KeyboardInterrupt at once, so that Ctrl+C always ends the program. With `then` (a :class:`Held`), the
    signals are held from the moment the stream's block ends, with no gap between the two.
    """

    def __init__(self, then=None):
        super().__init__()
        self.then = then

    def __enter__(self):
        self._install()
        return self

    def __exit__(self, *exc):
        if self.then is not None and self._old:
            self.then._adopt(self._old)
            self._old = {}
        self._restore()


class Held(_Handlers):
    """SIGINT and SIGTERM held from :meth:`start` (at once with ``start=True``) until the with-block ends, so
    that what it writes is written whole (a run's records, summary and --json; a calibration folder); then the
    signal ends the program (:class:`Interrupted`). A second signal while held ends it at once.

    Before :meth:`start` the block takes signals as it would without it (a run's stream has its own).
    """

    def __init__(self, start=False):
        super().__init__()
        self._start = start

    def __enter__(self):
        if self._start:
            self._install()
        return self

    def start(self):
        """Hold the signals from now on."""
        self._install()

    def __exit__(self, exc_type, *exc):
        self._restore()
        if self.signum is not None and exc_type is None:
            raise Interrupted(self.signum, f"{signal.Signals(self.signum).name} held until what was being written "
                                           "was whole")


class TermAsInterrupt:
    """SIGTERM (``kill``, ``timeout``, a scheduler's stop) raised as :class:`Interrupted` wherever the command is,
    as Python raises KeyboardInterrupt for Ctrl+C, so that what Ctrl+C cleans up SIGTERM cleans up too: a scene's
    pool of workers stopped (killed alone, the main process left its BEM workers computing for minutes), a
    temporary folder removed. Streams and writes take it over while they run (:class:`Interrupts`, :class:`Held`)
    and put this back after."""

    def __enter__(self):
        self._old = None
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGTERM, self._handler)
        return self

    @staticmethod
    def _handler(signum, frame):
        raise Interrupted(signum, signal.Signals(signum).name)

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGTERM, self._old)
