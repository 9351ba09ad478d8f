"""How the command line reports what went wrong: one line per error and per warning.

- :func:`one_line_warnings`: while a command runs, a warning (the toolkit's own UserWarnings,
  a library's RuntimeWarning) prints as ``warning: <message>`` on stderr, one line, without
  the source line and file position of Python's default format. Only the format changes:
  warning filters and recording (``warnings.catch_warnings(record=True)``, ``pytest.warns``)
  behave as before.
- :func:`processing`: names the input a piece of work reads. An exception that no reader
  turned into a :class:`~nerflocbench.errors.NerfLocBenchError` is reported against the
  innermost one active where it was raised (:func:`unexpected_line`:
  ``<file>: <what> failed (<reason>)``), so that even a failure nobody foresaw names the file
  and the step, never just an exception's type.
- :func:`reason`: an exception in words, for the types whose own message says little to a
  user (a too deeply nested JSON document, bytes that are not UTF-8, a linear-algebra step
  fed non-finite values).
"""

from __future__ import annotations

import os
import warnings
from contextlib import contextmanager
from typing import Iterator

from .errors import one_line

__all__ = ["one_line_warnings", "processing", "input_of", "reason", "unexpected_line"]

#: The attribute an exception carries once it has left a :func:`processing` block: the
#: innermost block's ``(path, what)``.
_INPUT_ATTR = "_nerflocbench_input"


def _format_warning(message, category, filename, lineno, line=None) -> str:
    text = " ".join(str(message).split())
    if not issubclass(category, UserWarning):  # a library's RuntimeWarning etc.: say which
        text = f"{text} ({category.__name__})"
    return f"warning: {text}\n"


@contextmanager
def one_line_warnings() -> Iterator[None]:
    """Within the block, every warning shown is one line ``warning: <message>`` (its text
    with whitespace runs made single spaces; a category other than UserWarning named after
    it): the default format adds the file, line number and the source line that raised it,
    which mean nothing to a user of the command line."""
    old = warnings.formatwarning
    warnings.formatwarning = _format_warning
    try:
        yield
    finally:
        warnings.formatwarning = old


@contextmanager
def processing(path: str | os.PathLike, what: str) -> Iterator[None]:
    """Mark the block as ``what`` (e.g. ``"reading the manifest"``) done on the file or
    folder ``path``. An exception leaving the block remembers the innermost such mark
    (:func:`input_of`); it is re-raised unchanged."""
    try:
        yield
    except Exception as exc:
        if getattr(exc, _INPUT_ATTR, None) is None:
            try:
                setattr(exc, _INPUT_ATTR, (os.fspath(path), what))
            except (AttributeError, TypeError):  # an exception type without attributes
                pass
        raise


def input_of(exc: BaseException) -> tuple[str, str] | None:
    """``(path, what)`` of the innermost :func:`processing` block ``exc`` left, or None."""
    found = getattr(exc, _INPUT_ATTR, None)
    return found if isinstance(found, tuple) and len(found) == 2 else None


def reason(exc: BaseException, limit: int = 240) -> str:
    """``exc`` in words, one line (``errors.one_line`` for the types not listed here)."""
    name = type(exc).__name__.lstrip("_")   # torch's linalg error is "_LinAlgError"
    if isinstance(exc, UnicodeDecodeError):
        bad = exc.object[exc.start:exc.start + 1]
        byte = f"byte 0x{bad[0]:02x} " if bad else ""
        return f"not UTF-8 text ({byte}at offset {exc.start})"
    if isinstance(exc, RecursionError):
        what = "JSON " if "JSON" in str(exc) else ""
        return f"{what}nested too deeply to be read (RecursionError)"
    if isinstance(exc, MemoryError):
        return "not enough memory (MemoryError)"
    if name == "LinAlgError":
        first = one_line(exc, limit).split(": ", 1)[-1]
        return (f"a linear-algebra step failed, typically on non-finite or huge values "
                f"(LinAlgError: {first})")[:limit]
    return one_line(exc, limit)


def unexpected_line(exc: BaseException) -> str:
    """The one line reporting an exception no reader foresaw: ``<file>: <what> failed
    (<reason>)`` when it left a :func:`processing` block, else just the reason (its type
    and first line)."""
    where = input_of(exc)
    if where is None:
        return reason(exc)
    path, what = where
    return f"{path}: {what} failed ({reason(exc)})"
