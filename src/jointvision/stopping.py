"""The signals that end a run: SIGINT (Ctrl-C), SIGTERM (``kill``, systemd, ``docker stop``) and SIGHUP (the
terminal closed) all end it as Ctrl-C does, with :class:`Stopped`, a ``KeyboardInterrupt``.

A loop that calls :func:`check` once per step (a frame, a control period) runs inside :func:`checked`: a signal
that arrives there is only recorded, and :func:`check` raises it at the next step's boundary, so that no row,
message or device command is cut in half and no compiled kernel is interrupted. A second signal while the
first waits is raised at once (a loop that no longer checks can still be stopped).

A stop that must run to its end (a lab run sending its servos to their safe position) runs inside
:func:`shielded`: the signals that arrive there are collected, not raised, so that the stop is never cut in
half; only a third one is raised at once (a stop that hangs can still be ended).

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
_shield: list[int] | None = None
#: signals a shielded block collects before the next one is raised at once
SHIELD_LIMIT = 2


def _handler(signum: int, _frame: object) -> None:
    global _pending
    if _shield is not None:
        if len(_shield) < SHIELD_LIMIT:
            _shield.append(signum)
            return
        raise Stopped(signum)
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


@contextmanager
def shielded() -> Iterator[list[int]]:
    """Within this block signals are collected in the list it yields (a signal already waiting for
    :func:`check` first), not raised; once it holds ``SHIELD_LIMIT`` the next signal is raised at once."""
    global _shield, _pending
    outer = _shield
    _shield = [] if outer is None else outer
    if _pending is not None:
        _shield.append(_pending)
        _pending = None
    try:
        yield _shield
    finally:
        _shield = outer


def signal_in(exc: BaseException) -> KeyboardInterrupt | None:
    """The signal (``KeyboardInterrupt``) behind ``exc``: ``exc`` itself, or one in its chain of causes (a
    signal inside a compiled kernel surfaces as a ``SystemError`` caused by it, possibly wrapped again)."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return e
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return None


def name(signum: int) -> str:
    """A signal's name: ``SIGTERM``."""
    return signal.Signals(signum).name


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
