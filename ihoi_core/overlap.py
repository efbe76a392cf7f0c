"""The latest-frame queue, and two frames in flight: the hands of frame t+1 (MediaPipe) while
the object of frame t (torch).

On two cores with one torch thread, MediaPipe and the object network can each hold a core. The
caller's thread runs the first stage; a second thread runs the second stage. Between them is a
size-1 hand-off where a newer first-stage output replaces a waiting one (latest wins, as the
node's input queue), so the outputs stay in input order and none is more than one frame old.
Each stage keeps its own state on its own thread (MediaPipe and torch: one instance per thread).
"""
from __future__ import annotations

import threading
import time
from collections import deque
from typing import Callable

import numpy as np


class HandOff:
    """A size-1 slot between two threads: a new item replaces (drops) the waiting one.

    The node's input queue (latest frame wins) and the hand-off between two stages.
    """

    def __init__(self):
        self._condition = threading.Condition()
        self._item = None
        self._has_item = False
        self._closed = False
        self.dropped = 0  # items replaced before a consumer took them

    def put(self, item) -> bool:
        """Queue `item`; True when it replaced (dropped) one that was still waiting."""
        with self._condition:
            if self._closed:
                return False
            replaced = self._has_item
            self.dropped += int(replaced)
            self._item, self._has_item = item, True
            self._condition.notify()
            return replaced

    def take(self, timeout: float | None = None):
        """The waiting item; None after `timeout` seconds (None: no limit) or once closed and
        empty."""
        with self._condition:
            self._condition.wait_for(lambda: self._has_item or self._closed, timeout)
            if not self._has_item:
                return None
            item, self._item, self._has_item = self._item, None, False
            return item

    def close(self, drop_waiting: bool = False) -> None:
        """No more items: takers return None once the waiting item is taken (or at once with
        `drop_waiting`); later puts are dropped."""
        with self._condition:
            self._closed = True
            if drop_waiting:
                self._item, self._has_item = None, False
            self._condition.notify_all()

    @property
    def closed(self) -> bool:
        return self._closed


FRESH_GAPS = 30  # arrival gaps in the frame interval's median
FRESH_DUE = 1.2  # the next frame is waited for until this many intervals after the stale one


class FrameQueue:
    """The node's input: the latest frame wins. With `fresh`, a frame that has waited more than
    half the camera's frame interval (the median gap between arrivals) is traded for the next
    one when that is due: the worker then starts on a frame that has just arrived, and the
    output is fresher for the same work. `on_drop` is called for every frame never taken."""

    def __init__(self, fresh: bool = True, on_drop=lambda: None, clock=time.perf_counter):
        self.fresh = fresh
        self._slot = HandOff()
        self._on_drop = on_drop
        self._clock = clock
        self._arrivals: deque[float] = deque(maxlen=FRESH_GAPS + 1)
        self._arrivals_lock = threading.Lock()  # put and take run on different threads

    def put(self, item) -> None:
        """Queue a frame that arrives now."""
        now = self._clock()
        with self._arrivals_lock:
            self._arrivals.append(now)
        if self._slot.put((item, now)):
            self._on_drop()

    def take(self, timeout: float | None = None):
        """(item, arrival time), or None after `timeout` seconds or once closed."""
        taken = self._slot.take(timeout)
        if taken is None or not self.fresh:
            return taken
        interval_s = self.interval_s()
        if interval_s is None:
            return taken
        arrived_s, now = taken[1], self._clock()
        wait_s = arrived_s + FRESH_DUE * interval_s - now
        if now - arrived_s <= interval_s / 2 or wait_s <= 0:
            return taken
        newer = self._slot.take(wait_s)
        if newer is None:
            return taken
        self._on_drop()
        return newer

    def interval_s(self) -> float | None:
        """The median gap between the last arrivals, seconds; None before there are enough."""
        with self._arrivals_lock:
            arrivals = np.array(self._arrivals)
        if len(arrivals) < FRESH_GAPS // 2:
            return None
        return float(np.median(np.diff(arrivals)))

    def close(self, drop_waiting: bool = False) -> None:
        self._slot.close(drop_waiting)

    @property
    def closed(self) -> bool:
        return self._slot.closed


class Overlapped:
    """first(item) on the caller's thread, second(first's output) on a thread of its own.

    `first` may return None (nothing for the second stage, e.g. a bad frame). An exception in
    `second` goes to `on_error` (the thread keeps serving); close() lets the waiting item
    finish and joins the thread within `timeout_s`.
    """

    def __init__(self, first: Callable, second: Callable,
                 on_error: Callable[[BaseException], None] | None = None,
                 name: str = 'second_stage'):
        self._first, self._second = first, second
        self._on_error = on_error
        self._handoff = HandOff()
        self._thread = threading.Thread(target=self._serve, name=name, daemon=True)
        self._thread.start()

    @property
    def dropped(self) -> int:
        """First-stage outputs replaced before the second stage took them."""
        return self._handoff.dropped

    def __call__(self, item) -> None:
        """Run the first stage on `item` here and hand its output to the second stage."""
        out = self._first(item)
        if out is not None:
            self._handoff.put(out)

    def _serve(self) -> None:
        while True:
            out = self._handoff.take()
            if out is None:
                return
            try:
                self._second(out)
            except Exception as error:  # noqa: BLE001 (one failing frame must not stop it)
                if self._on_error is None:
                    raise
                self._on_error(error)

    def close(self, timeout_s: float = 2.0) -> bool:
        """Stop after the waiting item; True when the second thread ended within timeout_s."""
        self._handoff.close()
        self._thread.join(timeout_s)
        return not self._thread.is_alive()
