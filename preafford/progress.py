"""Progress bars for long work: tqdm, redrawn sparingly when the output is not a terminal
(a log file would otherwise get a line per update)."""

from __future__ import annotations

import sys

from tqdm import tqdm as _tqdm

#: Seconds between redraws when stderr is a file or a pipe.
LOG_INTERVAL = 10.0


def tqdm(*args, **kwargs):
    """``tqdm.tqdm`` with ``mininterval`` raised for non-interactive output."""
    if not sys.stderr.isatty():
        kwargs.setdefault("mininterval", LOG_INTERVAL)
    return _tqdm(*args, **kwargs)
