"""The one exception of the flights package: :class:`FlightLogError`.

Owns the rule that a refusal or an import failure is one line of text (no newline, no
traceback), so the CLI can print it and exit 2.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import sys
from collections.abc import Iterator


class FlightLogError(ValueError):
    """A log cannot be imported, or a request on it is refused; the message is one line.

    Parameters
    ----------
    message : str
        What went wrong. Newlines and runs of white space are folded into single spaces.
    """

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(str(message).split()))


def one_line(exc: BaseException, limit: int = 200) -> str:
    """Render a library exception as a short single line (its type and first words).

    Parameters
    ----------
    exc : BaseException
        Any exception raised by a parsing library.
    limit : int
        Maximum number of characters kept from the exception text.
    """
    text = " ".join(str(exc).split()) or "no detail"
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return f"{type(exc).__name__}: {text}"


class _BoundedText:
    """A text sink keeping the first ``limit`` characters and counting the lines of the rest."""

    def __init__(self, limit: int = 4000) -> None:
        self.limit = limit
        self.parts: list[str] = []
        self.kept = 0
        self.lines = 0

    def write(self, text: str) -> int:
        self.lines += text.count("\n")
        if self.kept < self.limit:
            piece = text[: self.limit - self.kept]
            self.parts.append(piece)
            self.kept += len(piece)
        return len(text)

    def flush(self) -> None:
        """Nothing to flush (file protocol)."""

    def getvalue(self) -> str:
        return "".join(self.parts)


@contextlib.contextmanager
def quiet(logger: logging.Logger) -> Iterator[None]:
    """Capture what a parsing library prints on stdout/stderr and pass it to ``logger.debug``.

    pyulog and pymavlink print warnings ("unknown msg type", "File corruption detected")
    straight to the terminal; inside the import they become debug log records instead. Only
    the first 4000 characters are kept (a hostile file can make a library print millions of
    lines); the rest is counted.
    """
    buf = _BoundedText()
    try:
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
            yield
    finally:
        text = buf.getvalue().strip()
        if text:
            logger.debug("library output (%d lines): %s", buf.lines, " | ".join(text.splitlines()[:20]))


def _flush_c_stdio() -> None:
    """Flush the C library's stdio buffers (``fflush(NULL)``), where ctypes can reach libc."""
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # no libc symbols (unusual platforms): nothing buffered to lose
        pass


@contextlib.contextmanager
def silence_fds() -> Iterator[None]:
    """Send file descriptors 1 and 2 to ``/dev/null`` for the duration (C-level output too).

    Compiled parts of parsing libraries (pymavlink's Cython DataFlash indexer) print with
    ``fprintf`` below Python's ``sys.stdout``/``sys.stderr``, which :func:`quiet` cannot
    capture. This redirects the descriptors themselves, flushing Python's and C's buffers on
    both sides so nothing printed inside leaks out later. Process-wide: another thread's
    output to fd 1/2 is lost meanwhile (the importers run on the main thread).
    """
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    _flush_c_stdio()
    saved: list[tuple[int, int]] = []
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in (1, 2):
            try:
                saved.append((fd, os.dup(fd)))
            except OSError:  # fd not open: nothing to silence or restore
                continue
            os.dup2(devnull, fd)
        yield
    finally:
        _flush_c_stdio()
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)
