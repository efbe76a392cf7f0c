"""The progress bar of the long jobs (data generation, training, evaluation, `ihoi bag`).

tqdm on stderr, with its rate and ETA. On a terminal it redraws one line in place; on a log (CI,
a file, a pipe) it writes a whole line at most every LOG_INTERVAL_S instead of a carriage-return
redraw per step.
"""
from __future__ import annotations

import sys

from tqdm import tqdm

TERMINAL_INTERVAL_S = 0.5  # a terminal's line is redrawn at most this often
LOG_INTERVAL_S = 30.0  # a log gets a line at most this often (and one at the start and end)


def progress_bar(total: int | None, unit: str = 'it', initial: int = 0, stream=None,
                 enabled: bool = True) -> tqdm:
    """A tqdm bar counting `unit`s up to `total` (None: count and rate only), starting at
    `initial` (a resumed job); use its update(n), set_postfix_str(text) and close()."""
    stream = sys.stderr if stream is None else stream
    if getattr(stream, 'isatty', lambda: False)():
        return tqdm(total=total, initial=initial, unit=unit, file=stream, disable=not enabled,
                    mininterval=TERMINAL_INTERVAL_S, dynamic_ncols=True)
    return tqdm(total=total, initial=initial, unit=unit, file=_LogLines(stream),
                disable=not enabled, mininterval=LOG_INTERVAL_S, maxinterval=LOG_INTERVAL_S,
                ascii=True, ncols=80)


class _LogLines:
    """A stream for tqdm on a log: each redraw ('\\r' + status + padding) becomes one line."""

    def __init__(self, stream):
        self.stream = stream

    def write(self, text: str) -> None:
        line = text.replace('\r', '').rstrip()
        if line:
            self.stream.write(line + '\n')

    def flush(self) -> None:
        self.stream.flush()
