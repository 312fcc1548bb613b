"""The signals that end a run: SIGINT (Ctrl-C), SIGTERM (``kill``, systemd, ``docker stop``) and SIGHUP (the
terminal closed) all end it as Ctrl-C does, with :class:`Stopped`, a ``KeyboardInterrupt``.

A loop that calls :func:`check` once per step (a frame, a control period) runs inside :func:`checked`: a signal
that arrives there is only recorded, and :func:`check` raises it at the next step's boundary, so that no row,
message or device command is cut in half and no compiled kernel is interrupted. A second signal while the
first waits is raised at once (a loop that no longer checks can still be stopped).

:func:`install` sets the handlers; the command line does it for every command.
"""

import signal
from collections.abc import Callable, Iterator
from contextlib import contextmanager

#: the signals that stop a run (SIGHUP does not exist on Windows)
STOP_SIGNALS: tuple[signal.Signals, ...] = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))


class Stopped(KeyboardInterrupt):
    """A run stopped by a signal; ``signum`` says which, ``name`` spells it (``SIGTERM``)."""

    def __init__(self, signum: int) -> None:
        self.signum = int(signum)
        self.name = signal.Signals(signum).name
        super().__init__(self.name)

    @property
    def exit_code(self) -> int:
        """The shell's convention: 128 + the signal's number (130 for Ctrl-C, 143 for SIGTERM)."""
        return 128 + self.signum


_pending: int | None = None
_depth = 0


def _handler(signum: int, _frame: object) -> None:
    global _pending
    if _depth > 0 and _pending is None:
        _pending = signum
        return
    _pending = None
    raise Stopped(signum)


def pending() -> int | None:
    """The signal waiting for the next :func:`check`, if any."""
    return _pending


def check() -> None:
    """Raise :class:`Stopped` if a signal arrived since the last check."""
    global _pending
    if _pending is not None:
        signum, _pending = _pending, None
        raise Stopped(signum)


@contextmanager
def checked() -> Iterator[None]:
    """Within this block the caller calls :func:`check` at each step; a first signal waits for it."""
    global _depth
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1


def install() -> Callable[[], None]:
    """Make SIGINT, SIGTERM and SIGHUP raise :class:`Stopped` (from the main thread only: elsewhere this does
    nothing); returns a function that puts the previous handlers back."""
    previous: dict[int, object] = {}
    try:
        for sig in STOP_SIGNALS:
            current = signal.getsignal(sig)
            if current is signal.SIG_IGN:  # ignored on purpose (nohup, a batch worker): left so
                continue
            previous[sig] = current
            signal.signal(sig, _handler)
    except ValueError:  # not the main thread
        pass

    def restore() -> None:
        for sig, handler in previous.items():
            if handler is not None:  # None: a handler set outside Python, which cannot be put back
                signal.signal(sig, handler)  # type: ignore[arg-type]

    return restore
