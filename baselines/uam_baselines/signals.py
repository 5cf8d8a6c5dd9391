"""Ctrl-C and SIGTERM: a clean exit for the commands, a clean stop for long work.

A leaf module (the standard library only), so that the trainers, the seed runner and
the commands share one signal handling without importing each other.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable
from typing import Any

__all__ = ["cli_main", "SignalScope"]


def cli_main(main: Callable[[], Any]) -> Callable[..., Any]:
    """Wrap a CLI's ``main`` so that Ctrl-C (or SIGTERM) ends it with one line and
    the shell's status for that signal (130, 143), never a traceback."""

    def wrapped(*args, **kwargs):
        previous = signal.getsignal(signal.SIGTERM)
        if previous in (signal.SIG_DFL, None):
            signal.signal(signal.SIGTERM, _raise_interrupt)
        try:
            return main(*args, **kwargs)
        except KeyboardInterrupt as e:
            sig = e.args[0] if e.args and isinstance(e.args[0], int) else signal.SIGINT
            print(f"\ninterrupted ({signal.Signals(sig).name}); stopped", file=sys.stderr)
            raise SystemExit(128 + int(sig)) from None

    wrapped.__name__ = main.__name__
    wrapped.__doc__ = main.__doc__
    return wrapped


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(signum)


class SignalScope:
    """While inside ``with``: the first SIGINT/SIGTERM calls :meth:`first` (the work stops
    cleanly), a second raises KeyboardInterrupt at once. Handlers are only installed in the
    main thread, and the previous ones come back on exit."""

    def __init__(self):
        self.signum: int | None = None
        self.old: dict = {}

    def first(self, signum: int) -> None:
        """What the first signal does (subclasses)."""

    def _handle(self, signum, frame):
        if self.signum is not None:
            raise KeyboardInterrupt(signum)
        self.signum = signum
        self.first(signum)

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self.old[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc):
        for s, h in self.old.items():
            signal.signal(s, h)
        return False
