"""Ctrl-C and SIGTERM for the commands that fly a mission (``swarm run``, ``swarm simulate``): asked
to stop, they stop flying and keep what was flown.

Python's own SIGINT handler raises ``KeyboardInterrupt`` at whatever line is running (a half-taken
step, a time series half written, the processes of a run left without their stop), and SIGTERM's
default ends the process at once. Within an ``Interrupt`` block the two only count the request;
the driver looks at it between steps, stops flying, and writes its results as usual, marked
incomplete. Asked a second time, ``swarm run`` stops its processes at once instead of letting them
finish their step; a third request raises ``KeyboardInterrupt`` as Python would, for a user who
wants out whatever is lost.

A terminal's Ctrl-C goes to its whole foreground process group. The processes of a run are each
in a session of their own (``swarm.runtime.spawner``), as are the plot workers, and the fork
server ignores SIGINT (``multiprocessing.forkserver``): the launcher alone hears it, and stops
the others in order.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from types import FrameType, TracebackType
from typing import Any

SIGNALS = (signal.SIGINT, signal.SIGTERM)
ABANDON_AT = 3
"""The request that raises ``KeyboardInterrupt`` instead of being counted."""


class Interrupt:
    """SIGINT and SIGTERM counted, not acted on, while the ``with`` block runs (in the main
    thread; elsewhere the handlers cannot be set and nothing changes). A signal ignored when the
    block starts stays ignored; the previous handlers are put back at its end."""

    def __init__(self, on_request: Callable[[], None] | None = None) -> None:
        """``on_request``: called at the first request, in the signal handler (it must be quick:
        set a flag)."""
        self._on_request = on_request
        self.count = 0
        """Requests so far."""
        self.signal: signal.Signals | None = None
        """The first request's signal."""
        self._event = threading.Event()
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> Interrupt:
        if threading.current_thread() is threading.main_thread():
            for signum in SIGNALS:
                if signal.getsignal(signum) == signal.SIG_IGN:
                    continue  # as Python does: a shell ignores SIGINT for its background jobs
                self._previous[signum] = signal.signal(signum, self._on_signal)
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous.clear()

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.count += 1
        if self.signal is None:
            self.signal = signal.Signals(signum)
            if self._on_request is not None:
                self._on_request()
        self._event.set()
        if self.count >= ABANDON_AT:
            raise KeyboardInterrupt

    def request(self, signum: int = signal.SIGINT) -> None:
        """Count a request as if the signal had come (tests; a caller that stops for its own
        reasons)."""
        self._on_signal(signum, None)

    @property
    def requested(self) -> bool:
        return self._event.is_set()

    @property
    def urgent(self) -> bool:
        """Asked more than once: stop without waiting for anything."""
        return self.count >= 2

    @property
    def exit_code(self) -> int:
        """The shell's code for a process ended by the first request's signal (130 for SIGINT)."""
        return 128 + int(self.signal) if self.signal is not None else 0

    @property
    def name(self) -> str | None:
        """The first request's signal name (``SIGINT``), or None."""
        return self.signal.name if self.signal is not None else None
