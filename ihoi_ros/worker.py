"""The node's plumbing that needs no ROS: throttled warnings and latency stats."""
from __future__ import annotations

import re
import threading
import time
from collections import defaultdict, deque

import numpy as np


class ThrottledWarnings:
    """Lets a warning through at most once per `period_s` per kind of problem, at most
    `max_per_period` of all kinds together, each cut to `max_chars`: a bounded log whatever the
    input.

    The kind is what the caller passes (e.g. `InputError.kind`, which no input value changes);
    without one it is the message's first `_KIND_CHARS` characters with numbers and quoted text
    blanked, so 'truncated image data: 10 bytes' and '...: 12 bytes' are one problem.
    """

    def __init__(self, period_s: float = 5.0, clock=time.monotonic, max_per_period: int = 10,
                 max_chars: int = 400):
        self._period_s = period_s
        self._clock = clock
        self._max_per_period = max_per_period
        self._max_chars = max_chars
        self._last_s: dict[str, float] = {}  # kind -> when it was last let through
        self._suppressed: dict[str, int] = defaultdict(int)  # held back since then
        self._recent: deque[float] = deque()  # when the warnings of the last period went out

    def filter(self, message: str, kind: str | None = None) -> str | None:
        """The text to log now (with how many were held back), or None to stay quiet."""
        kind = kind or problem_kind(message)
        now = self._clock()
        while self._recent and now - self._recent[0] >= self._period_s:
            self._recent.popleft()
        if (now - self._last_s.get(kind, -np.inf) < self._period_s
                or len(self._recent) >= self._max_per_period):
            if kind in self._last_s or len(self._suppressed) < 256:  # bounded memory
                self._suppressed[kind] += 1
            return None
        if len(self._last_s) > 256:  # forget kinds quiet for a period: bounded memory
            for stale in [k for k, t in self._last_s.items() if now - t >= self._period_s]:
                del self._last_s[stale]
        self._last_s[kind] = now
        self._recent.append(now)
        held_back = self._suppressed.pop(kind, 0)
        if len(message) > self._max_chars:
            message = message[:self._max_chars - 1] + '\u2026'
        return message + (f' ({held_back} similar since the last warning)' if held_back else '')


_KIND_CHARS = 60


def problem_kind(message: str) -> str:
    """A message's kind when none is given: its start, with numbers and quoted text blanked."""
    text = re.sub(r"'[^']*'?|\"[^\"]*\"?", "'*'", message[:4 * _KIND_CHARS])
    return re.sub(r'[-+]?\d[\d.e+-]*', '#', text)[:_KIND_CHARS]


class StageStats:
    """Per-stage latency samples and event counters of one reporting window; thread-safe."""

    def __init__(self, max_samples: int = 10000):
        self._lock = threading.Lock()
        self._max_samples = max_samples
        self._samples_ms: dict[str, list[float]] = defaultdict(list)
        self.totals: dict[str, int] = defaultdict(int)  # counters since start
        self._window_counts: dict[str, int] = defaultdict(int)

    def add_timings(self, timings_ms: dict[str, float]) -> None:
        with self._lock:
            for stage, value in timings_ms.items():
                samples = self._samples_ms[stage]
                if len(samples) < self._max_samples:
                    samples.append(float(value))

    def count(self, event: str, n: int = 1) -> None:
        with self._lock:
            self.totals[event] += n
            self._window_counts[event] += n

    def take_window(self) -> tuple[dict[str, tuple[float, float, int]], dict[str, int]]:
        """({stage: (median_ms, p90_ms, samples)}, {event: count}) since the last call; resets."""
        with self._lock:
            samples, self._samples_ms = self._samples_ms, defaultdict(list)
            counts, self._window_counts = dict(self._window_counts), defaultdict(int)
        latency = {stage: (float(np.median(v)), float(np.percentile(v, 90)), len(v))
                   for stage, v in samples.items() if v}
        return latency, counts


def window_summary(latency_ms: dict[str, tuple[float, float, int]], counts: dict[str, int],
                   period_s: float) -> tuple[str, dict[str, str]]:
    """One log line and the diagnostics key/values for a window from `StageStats.take_window`."""
    count = {event: counts.get(event, 0)
             for event in ('received', 'processed', 'dropped', 'lost', 'bad', 'errors',
                           'with_hand', 'objects')}
    line = (f"{count['received']} received, {count['processed']} processed "
            f"({count['processed'] / period_s:.1f} Hz), {count['dropped']} dropped, "
            f"{count['lost']} lost in transport, "
            f"{count['bad']} bad, {count['errors']} failed, {count['with_hand']} with a hand, "
            f"{count['objects']} object meshes")
    values = {f'{event}_in_window': str(n) for event, n in count.items()}
    values['window_s'] = f'{period_s:g}'
    for stage, (median, p90, _) in latency_ms.items():
        values[f'{stage}_ms_median'], values[f'{stage}_ms_p90'] = f'{median:.1f}', f'{p90:.1f}'
    if latency_ms:
        line += '; latency ms median/p90: ' + ', '.join(
            f'{stage} {median:.0f}/{p90:.0f}' for stage, (median, p90, _) in latency_ms.items())
    return line, values
