"""The one exception of the flights package: :class:`FlightLogError`.

Owns the rule that a refusal or an import failure is one line of text (no newline, no
traceback), so the CLI can print it and exit 2.
"""

from __future__ import annotations

import contextlib
import io
import logging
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


@contextlib.contextmanager
def quiet(logger: logging.Logger) -> Iterator[None]:
    """Capture what a parsing library prints on stdout/stderr and pass it to ``logger.debug``.

    pyulog and pymavlink print warnings ("unknown msg type", "File corruption detected")
    straight to the terminal; inside the import they become debug log records instead.
    """
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
            yield
    finally:
        text = buf.getvalue().strip()
        if text:
            logger.debug("library output: %s", " | ".join(text.splitlines()[:20]))
