"""A one-line progress bar with iterations per second and ETA (no tqdm dependency)."""
from __future__ import annotations

import sys
import time


class ProgressBar:
    """Redraws at most every `min_interval_s` on a stream: step/total, rate, ETA and a message."""

    def __init__(self, total: int, start: int = 0, stream=sys.stderr, min_interval_s: float = 1.0):
        self.total, self.start, self.stream = total, start, stream
        self.min_interval_s = min_interval_s
        self.t0 = time.perf_counter()
        self.last = 0.0

    def update(self, step: int, message: str = '', force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self.last < self.min_interval_s:
            return
        self.last = now
        done = step - self.start
        rate = done / max(now - self.t0, 1e-9)
        eta = (self.total - step) / rate if rate > 0 else float('inf')
        frac = step / max(self.total, 1)
        bar = '#' * int(frac * 20)
        self.stream.write(f'\r[{bar:<20s}] {step}/{self.total} {rate:.2f} it/s '
                          f'ETA {_hms(eta)} {message}  ')
        self.stream.flush()

    def close(self) -> None:
        self.stream.write('\n')
        self.stream.flush()


def _hms(seconds: float) -> str:
    if seconds == float('inf'):
        return '--:--'
    s = int(seconds)
    return f'{s // 3600:d}:{s // 60 % 60:02d}:{s % 60:02d}'
