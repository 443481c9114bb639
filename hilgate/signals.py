"""SIGTERM/SIGINT/SIGHUP as a request to stop: a handler installed for the duration of a run (main thread only),
and a signal's name. Imports nothing of the project: the services and `hilgate sim` use it alike. SIGHUP (the
terminal of a console run closed, or `systemctl kill -s HUP`) stops like SIGTERM: left to its default action
it would end the process at once, drives enabled and no quick stop; there is nothing to reload."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterable, Iterator
from typing import Any

EXIT_INTERRUPTED = 130  # as a shell reports a command ended by Ctrl-C (SIGINT)
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)  # each one a request to stop cleanly


def exit_status_of(name: str | None) -> int:
    """The exit status of a command stopped by the signal `name` (as `signal_name` gives it): 128 + its number,
    as a shell reports a command ended by that signal (130 SIGINT, 143 SIGTERM, 129 SIGHUP); EXIT_INTERRUPTED for
    a name that is no signal's."""
    try:
        return 128 + signal.Signals[name].value if name is not None else EXIT_INTERRUPTED
    except KeyError:
        return EXIT_INTERRUPTED


def signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return str(signum)


@contextlib.contextmanager
def signal_handlers(handler: Callable[[int, Any], None],
                    signals: Iterable[int] = STOP_SIGNALS) -> Iterator[None]:
    """Install `handler` for the signals (main thread only; elsewhere nothing is installed)."""
    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for s in signals:
            previous[s] = signal.signal(s, handler)
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
