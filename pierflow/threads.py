"""The torch thread count: fixed for a measurement or a run, and restored afterwards.

On a shared 2-core machine more intra-op threads than free cores slow batched inference down
several-fold, so every timed or batched run fixes the count and records it.  ``using(n)`` is the
one way to fix it for a block: the count in force before is restored however the block ends.
"""
from __future__ import annotations

from contextlib import contextmanager


def set_threads(threads: int | None) -> int | None:
    """Fix the torch intra-op thread count (``None`` leaves it); returns the count in force."""
    try:
        import torch
    except ImportError:  # pragma: no cover
        return None
    if threads is not None:
        torch.set_num_threads(int(threads))
    return torch.get_num_threads()


@contextmanager
def using(threads: int | None):
    """``with threads.using(1) as n: ...`` runs the block with that many torch threads (``None``:
    the count in force) and yields the count; the previous count is restored on the way out,
    also when the block raises."""
    before = set_threads(None)
    set_threads(threads)
    try:
        yield set_threads(None)
    finally:
        set_threads(before)


torch_threads = using      # the name the selector and the timing study import
