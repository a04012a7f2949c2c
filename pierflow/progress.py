"""Progress that fits where it is shown: a tqdm bar on a terminal, one line per phase in a log.

A bar redrawn with carriage returns turns a log file or a CI transcript into hundreds of
kilobytes of noise.  ``bar(total, desc)`` returns a tqdm bar only when standard error is a
terminal; otherwise a ``PhaseLine`` that counts silently and prints a single line when the
phase ends: what ran, how many, how fast, how long.
"""
from __future__ import annotations

import sys
import time


class PhaseLine:
    """The tqdm subset the package uses (``update``, ``n``, ``refresh``, ``set_postfix``, ``close``)."""

    def __init__(self, total: int | None, desc: str, unit: str = "it", file=None):
        self.total, self.desc, self.unit = total, desc, unit
        self.n = 0
        self.postfix = ""
        self.file = file or sys.stdout      # a log line, not an error (a notebook shows stderr in red)
        self._t0 = time.perf_counter()
        self._closed = False

    def update(self, k: int = 1) -> None:
        self.n += k

    def refresh(self) -> None:
        """Nothing to redraw in a log."""

    def set_postfix(self, **kw) -> None:
        self.postfix = ", ".join(f"{k} {v}" for k, v in kw.items())

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        dt = time.perf_counter() - self._t0
        of = f"/{self.total}" if self.total is not None else ""
        rate = f", {self.n / dt:.1f} {self.unit}/s" if dt > 0 and self.n else ""
        tail = f", {self.postfix}" if self.postfix else ""
        print(f"{self.desc}: {self.n}{of} {self.unit} in {dt:.1f} s{rate}{tail}", file=self.file, flush=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def on_terminal(stream=None) -> bool:
    stream = stream or sys.stderr
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def bar(total: int | None, desc: str, unit: str = "it", enabled: bool = True, leave: bool = False):
    """A progress reporter: ``None`` when disabled, tqdm on a terminal, else a ``PhaseLine``."""
    if not enabled:
        return None
    if on_terminal():
        from tqdm.auto import tqdm
        return tqdm(total=total, desc=desc, unit=unit, leave=leave, dynamic_ncols=True, file=sys.stderr)
    return PhaseLine(total, desc, unit)
