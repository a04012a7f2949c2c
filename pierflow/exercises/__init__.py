"""The checks behind the chapters' graded exercises (each chapter's ``## Exercises`` section).

A chapter's check cell is ``grader.check("cNN_name")`` (otter-grader); its test calls one function
of ``pierflow.exercises.chNN`` with what the student wrote, looked up by name in the notebook
(``None`` when the name is missing).  A check that finds the answer wrong raises :class:`Fail`, an
``AssertionError`` whose one message says what was measured, what was expected and why; otter shows
that message under the check cell, and nothing else raises past it.

The checks test properties and invariants where they can (a radius from a rollout, a loss that
vanishes on the expert chunk, an interval against ``scipy.stats``).  Where an exercise has one
number for an answer, the check holds only a seeded random projection or a digest of it, so reading
a check does not give the answer away.
"""
from __future__ import annotations

import hashlib

import numpy as np


class Fail(AssertionError):
    """A wrong or missing answer: the message is the lesson, shown in place of a traceback."""


def expect(ok, message: str) -> None:
    """Fail with ``message`` unless ``ok``."""
    if not ok:
        raise Fail(message)


def given(value, name: str):
    """The student's ``name``; fails while it is missing or still ``...``."""
    expect(value is not None and value is not Ellipsis,
           f"`{name}` is not set yet: replace the `...` of its cell with your answer and run that cell")
    return value


def call(fn, name: str, *args, about: str = "", **kwargs):
    """``fn(*args, **kwargs)`` of the student's function ``name``; any error becomes a :class:`Fail`.

    ``about`` says what the check measures; the message of a missing answer ends with it."""
    then = f"; this check measures {about}" if about else ""
    expect(fn is not None and fn is not Ellipsis, f"`{name}` is not defined yet: run its cell{then}")
    expect(callable(fn), f"`{name}` should be a function, but it is a {type(fn).__name__}")
    try:
        out = fn(*args, **kwargs)
    except NotImplementedError:
        raise Fail(f"`{name}` still raises NotImplementedError: write its body, then run its cell{then}") from None
    except Fail:
        raise
    except Exception as err:  # the student's bug, reported in one line
        raise Fail(f"`{name}` raised {type(err).__name__}: {err}") from None
    expect(out is not None and out is not Ellipsis,
           f"`{name}` returned nothing (its body still holds `...` or lacks a `return`){then}")
    return out


def number(value, name: str) -> float:
    """``value`` as one finite float, or a :class:`Fail` that says what it was."""
    try:
        x = float(np.asarray(value, dtype=float).reshape(()))
    except (TypeError, ValueError):
        raise Fail(f"`{name}` should be one number, but it is {type(value).__name__} {value!r:.60}") from None
    expect(np.isfinite(x), f"`{name}` is {x}, not a finite number")
    return x


def on_val_cases(fn, name: str, cases: int, about: str) -> list[float]:
    """The student's ``name(case)`` on validation cases ``0 .. cases-1``, each one finite number."""
    from ..env import scenarios
    return [number(call(fn, name, scenarios.sample(i, "val"), about=about), f"{name}(case)") for i in range(cases)]


def array(value, name: str, shape=None) -> np.ndarray:
    """``value`` as a finite float array (of ``shape`` when given), or a :class:`Fail`."""
    try:
        x = np.asarray(value.detach() if hasattr(value, "detach") else value, dtype=float)
    except (TypeError, ValueError):
        raise Fail(f"`{name}` should be an array of numbers, but it is {type(value).__name__}") from None
    if shape is not None:
        expect(x.shape == tuple(shape), f"`{name}` has shape {x.shape}; expected {tuple(shape)}")
    expect(np.all(np.isfinite(x)), f"`{name}` holds non-finite values (nan or inf)")
    return x


def projection(x, seed: int = 0, k: int = 3) -> np.ndarray:
    """``k`` seeded random projections of ``x``: compare an answer with a hidden one without showing it."""
    x = np.asarray(x, dtype=float).ravel()
    return np.random.default_rng(seed).standard_normal((k, x.size)) @ x


def digest(value) -> str:
    """A short digest of an exact answer (an integer, a name, a tuple of them)."""
    return hashlib.sha256(repr(value).encode()).hexdigest()[:12]
