"""Stop requests: Ctrl-C (SIGINT) and SIGTERM end a run at the next step instead of killing it.

While a :class:`StopRequest` is active, the first SIGINT or SIGTERM only sets a flag that the
closed loop reads after each step, so a compiled solver call in progress finishes, the run ends
with outcome ``interrupted`` and what it recorded is saved. A second signal raises
KeyboardInterrupt at once (the loop still keeps its record). The exit status of an interrupted
command is 128 + the signal number (130 for SIGINT, 143 for SIGTERM), as shells report it.
"""

from __future__ import annotations

import logging
import signal
import threading
from types import FrameType, TracebackType

log = logging.getLogger(__name__)

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopRequest:
    """A context manager that turns SIGINT and SIGTERM into a stop flag (main thread only;
    elsewhere it installs nothing and only :meth:`set` sets the flag)."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.signal: int | None = None
        """The signal that asked to stop, or None."""
        self._previous: dict[int, object] = {}

    def is_set(self) -> bool:
        return self._event.is_set()

    def set(self, signum: int | None = None) -> None:
        """Ask to stop (as a signal would)."""
        if self.signal is None:
            self.signal = signum
        self._event.set()

    @property
    def exit_status(self) -> int | None:
        """128 + the signal number once a signal asked to stop, else None."""
        return None if self.signal is None else 128 + int(self.signal)

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self._event.is_set():
            raise KeyboardInterrupt
        self.set(signum)
        log.warning(
            "%s: stopping after the current step (again to stop at once)",
            signal.Signals(signum).name,
        )

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for s in SIGNALS:
                self._previous[s] = signal.signal(s, self._handle)
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous.clear()
