"""Progress reporting that suits where the output goes.

On a terminal, a tqdm bar redrawn in place. Anywhere else (a log file, a CI job, ``make demo >
log``), one plain line every ``interval_s`` seconds and one when the work ends: a redrawn bar
written to a file becomes tens of thousands of ``\\r`` updates that nobody can read.

``progress_bar`` returns an object with the part of tqdm's interface spacepose uses: iteration over
a wrapped iterable, ``update(n)``, ``set_postfix(**values)``, ``close()`` and use as a context
manager.
"""

from __future__ import annotations

import sys
import time
from typing import Any, Iterable, Iterator, TextIO

LINE_INTERVAL_S = 10.0  # seconds between two plain progress lines


def _is_terminal(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):  # a closed or replaced stream
        return False


class LineProgress:
    """Progress as plain lines, ``desc: n/total (p %) rate/s, eta m:ss [postfix]``, at most one a
    ``interval_s`` seconds, plus a last line on ``close`` (time measured with time.monotonic)."""

    def __init__(self, iterable: Iterable | None = None, total: int | None = None, desc: str = "",
                 unit: str = "it", initial: int = 0, stream: TextIO | None = None,
                 interval_s: float = LINE_INTERVAL_S) -> None:
        self.iterable = iterable
        if total is None and iterable is not None and hasattr(iterable, "__len__"):
            total = len(iterable)  # type: ignore[arg-type]
        self.total = total
        self.desc = desc
        self.unit = unit
        self.n = initial
        self.initial = initial
        self.stream = stream if stream is not None else sys.stderr
        self.interval_s = interval_s
        self.started = time.monotonic()
        self.last_line = self.started
        self.postfix = ""
        self.closed = False

    def __iter__(self) -> Iterator[Any]:
        if self.iterable is None:
            raise TypeError("LineProgress: nothing to iterate; pass an iterable")
        try:
            for item in self.iterable:
                yield item
                self.update(1)
        finally:
            self.close()

    def __enter__(self) -> "LineProgress":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def set_postfix(self, **values: Any) -> None:
        self.postfix = ", ".join(f"{k}={v}" for k, v in values.items())

    def update(self, n: int = 1) -> None:
        self.n += n
        now = time.monotonic()
        if now - self.last_line >= self.interval_s:
            self.last_line = now
            self._write(now)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            if self.n > self.initial:
                self._write(time.monotonic())

    def line(self, now: float) -> str:
        """The text of one progress line at time ``now``."""
        elapsed = max(1e-9, now - self.started)
        rate = (self.n - self.initial) / elapsed
        text = f"{self.desc}: {self.n}"
        if self.total:
            text += f"/{self.total} ({100.0 * self.n / self.total:.0f} %)"
        text += f" {rate:.1f} {self.unit}/s, {_clock(elapsed)} elapsed"
        if self.total and rate > 0 and self.n < self.total:
            text += f", eta {_clock((self.total - self.n) / rate)}"
        if self.postfix:
            text += f" [{self.postfix}]"
        return text

    def _write(self, now: float) -> None:
        self.stream.write(self.line(now) + "\n")
        self.stream.flush()


class _Silent:
    """What ``progress_bar`` gives when progress is off: the same interface, no output."""

    def __init__(self, iterable: Iterable | None = None) -> None:
        self.iterable = iterable

    def __iter__(self) -> Iterator[Any]:
        return iter(self.iterable if self.iterable is not None else ())

    def __enter__(self) -> "_Silent":
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def set_postfix(self, **values: Any) -> None:
        pass

    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(iterable: Iterable | None = None, *, total: int | None = None, desc: str = "",
                 unit: str = "it", initial: int = 0, enabled: bool = True, leave: bool = True):
    """A tqdm bar on a terminal, plain lines (``LineProgress``) elsewhere, nothing when not
    ``enabled``. ``leave=False`` clears a terminal bar when it ends (lines always stay)."""
    if not enabled:
        return _Silent(iterable)
    if _is_terminal(sys.stderr):
        from tqdm import tqdm

        return tqdm(iterable, total=total, desc=desc, unit=unit, initial=initial, leave=leave, dynamic_ncols=True)
    return LineProgress(iterable, total=total, desc=desc, unit=unit, initial=initial)


def _clock(seconds: float) -> str:
    minutes, secs = divmod(int(round(seconds)), 60)
    return f"{minutes}:{secs:02d}"
