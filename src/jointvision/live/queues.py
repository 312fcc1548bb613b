"""Hand-over between the estimator's thread and a sink's own thread, never blocking the estimator.

``LatestSlot`` keeps only the newest item (frames for a page: a new one replaces the one not yet taken);
``DropQueue`` keeps up to ``capacity`` items in order (log messages) and drops new ones when full. Both count
what they drop. ``Worker`` runs a handler over a ``DropQueue`` on a daemon thread.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

T = TypeVar("T")


@dataclass
class SinkStats:
    """What a sink did: items ``sent`` (written, published, shown), ``dropped`` (not, to keep up) and a note."""

    name: str
    sent: int = 0
    dropped: int = 0
    note: str = ""

    @property
    def text(self) -> str:
        return f"{self.name}: {self.sent} sent, {self.dropped} dropped" + (f" ({self.note})" if self.note else "")


class LatestSlot(Generic[T]):
    """The newest item only: ``put`` replaces an item not yet taken (counted in ``dropped``); ``take`` waits for
    one newer than the last it returned."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._item: T | None = None
        self._seq = 0
        self.dropped = 0
        self._taken = 0
        self.closed = False

    def put(self, item: T) -> None:
        with self._cond:
            if self._item is not None and self._taken < self._seq:
                self.dropped += 1
            self._item = item
            self._seq += 1
            self._cond.notify_all()

    @property
    def seq(self) -> int:
        return self._seq

    def peek(self) -> tuple[int, T | None]:
        with self._cond:
            return self._seq, self._item

    def take(self, after: int, timeout_s: float) -> tuple[int, T | None]:
        """(seq, item) of an item newer than ``after``, or (after, None) after ``timeout_s`` or once closed."""
        with self._cond:
            self._cond.wait_for(lambda: self._seq > after or self.closed, timeout_s)
            if self._seq <= after:
                return after, None
            self._taken = self._seq
            return self._seq, self._item

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()


class DropQueue(Generic[T]):
    """Up to ``capacity`` items in order; ``put`` returns False (and counts a drop) when full."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError("capacity must be at least 1")
        self.capacity = capacity
        self._items: deque[T] = deque()
        self._cond = threading.Condition()
        self.dropped = 0
        self.closed = False

    def put(self, item: T) -> bool:
        with self._cond:
            if self.closed or len(self._items) >= self.capacity:
                self.dropped += 1
                return False
            self._items.append(item)
            self._cond.notify()
            return True

    def __len__(self) -> int:
        return len(self._items)

    def get(self, timeout_s: float | None = None) -> tuple[bool, T | None]:
        """(True, item), or (False, None) when closed and empty (or on timeout)."""
        with self._cond:
            self._cond.wait_for(lambda: self._items or self.closed, timeout_s)
            if self._items:
                return True, self._items.popleft()
            return False, None

    def close(self) -> None:
        """No more items: ``get`` returns what is left, then (False, None)."""
        with self._cond:
            self.closed = True
            self._cond.notify_all()


class Worker(Generic[T]):
    """``handle(item)`` for every item of a ``DropQueue`` on a daemon thread; ``finish()`` handles what is left,
    then stops. ``start()`` and ``stop()`` run on that thread before the first item and after the last (a
    library whose objects belong to the thread that made them); an exception in ``start`` is raised by the
    constructor. An exception in ``handle`` stops the handling: ``error`` holds it and later items are dropped."""

    def __init__(self, name: str, handle: Callable[[T], None], capacity: int = 1024,
                 start: Callable[[], None] | None = None, stop: Callable[[], None] | None = None) -> None:
        self.queue: DropQueue[T] = DropQueue(capacity)
        self._handle, self._start, self._stop = handle, start, stop
        self.error: BaseException | None = None
        self.handled = 0
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()
        self._ready.wait()
        if self.error is not None:
            self._thread.join()
            raise self.error

    def _run(self) -> None:
        try:
            if self._start is not None:
                self._start()
        except BaseException as exc:  # noqa: BLE001 - raised by the constructor
            self.error = exc
            self._ready.set()
            return
        self._ready.set()
        while True:
            ok, item = self.queue.get()
            if not ok:
                break
            if self.error is not None:
                continue
            try:
                self._handle(item)  # type: ignore[arg-type]
                self.handled += 1
            except BaseException as exc:  # noqa: BLE001 - reported by the sink's close(); the estimator goes on
                self.error = exc
                self.queue.close()
        if self._stop is not None:
            try:
                self._stop()
            except BaseException as exc:  # noqa: BLE001
                self.error = self.error or exc

    def put(self, item: T) -> bool:
        if self.error is not None:
            self.queue.dropped += 1
            return False
        return self.queue.put(item)

    @property
    def dropped(self) -> int:
        return self.queue.dropped

    def finish(self, timeout_s: float = 30.0) -> None:
        self.queue.close()
        self._thread.join(timeout_s)
