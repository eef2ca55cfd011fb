"""Reading and writing files an attacker on the same machine may have prepared.

Owns the two rules every reader and writer of the package follows:

- an input named by a user (a scenario's series CSV) is read only if it is a regular file
  (never a FIFO, a device such as ``/dev/zero`` or a socket, which hang or never end) and
  not larger than a cap, checked on the open descriptor;
- an output is never written through whatever already sits at its name (a planted symlink,
  a hard link to someone else's file): :func:`atomic_writer` writes to a new temporary file
  created exclusively in the destination folder (``O_CREAT | O_EXCL | O_NOFOLLOW``, a random
  name) and renames it over the name, which replaces a link rather than following it. A
  failure (a full disk) removes the temporary file and leaves the previous file, if any, as
  it was.

Standard library only; no project imports.
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

#: Permission bits of written files (``mkstemp`` creates 0600).
FILE_MODE = 0o644


class FileRefusedError(ValueError):
    """An input file is not a regular file, or is larger than allowed; the message says which."""


def read_regular(path: str | os.PathLike[str], max_bytes: int) -> bytes:
    """The content of a regular file of at most ``max_bytes`` bytes.

    Opened without blocking (a FIFO without a writer does not hang the open), then checked
    on the descriptor, so a file swapped after a check is still refused.

    Parameters
    ----------
    path : str or path-like
        The file.
    max_bytes : int
        Largest size accepted, bytes.

    Returns
    -------
    bytes

    Raises
    ------
    FileRefusedError
        Not a regular file, or larger than ``max_bytes``.
    OSError
        Cannot be opened or read.
    """
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
    fd = os.open(path, flags)
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise FileRefusedError(f"{path}: not a regular file ({_kind(st.st_mode)})")
        if st.st_size > max_bytes:
            raise FileRefusedError(f"{path}: {st.st_size} bytes, larger than {max_bytes}")
        chunks, total = [], 0
        while total <= max_bytes:
            chunk = os.read(fd, min(1 << 20, max_bytes + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
        if total > max_bytes:
            raise FileRefusedError(f"{path}: grew beyond {max_bytes} bytes while read")
        return b"".join(chunks)
    finally:
        os.close(fd)


def _kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return "not a regular file"


def check_output_file(path: str | os.PathLike[str]) -> Path:
    """Refuse, before any work, an output file name that cannot be written.

    Parameters
    ----------
    path : str or path-like
        The file to be written (its folder must exist or be creatable by the caller).

    Returns
    -------
    Path

    Raises
    ------
    IsADirectoryError
        The name is a folder (``os.replace`` could not put a file there).
    """
    p = Path(path)
    if p.is_dir() and not p.is_symlink():
        raise IsADirectoryError(errno.EISDIR, "is a folder, not a file name", str(p))
    return p


@contextlib.contextmanager
def atomic_writer(
    path: str | os.PathLike[str], mode: str = "w", *, encoding: str | None = "utf-8", newline: str | None = None
) -> Iterator[IO[Any]]:
    """A file object that becomes ``path`` when the block ends without an exception.

    The data goes to a new file created exclusively (``O_EXCL | O_NOFOLLOW``, random name
    ``.NAME.XXXX.tmp``) in ``path``'s folder, which is renamed over ``path`` at the end:
    a symlink or hard link planted at ``path`` is replaced, never written through, and a
    reader never sees half a file. On any exception (``ENOSPC``, an interrupt) the temporary
    file is removed and ``path`` is left as it was.

    Parameters
    ----------
    path : str or path-like
        Destination; its folder must exist.
    mode : str
        ``"w"`` (text) or ``"wb"`` (binary).
    encoding, newline : str or None
        As for :func:`open`, text mode only.

    Yields
    ------
    file object
    """
    p = Path(path)
    check_output_file(p)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        os.fchmod(fd, FILE_MODE)
        kwargs = {} if "b" in mode else {"encoding": encoding, "newline": newline}
        with os.fdopen(fd, mode, **kwargs) as fh:
            fd = -1
            yield fh
        os.replace(tmp, p)
    except BaseException as exc:
        if fd >= 0:
            os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.filename is None and exc.errno is not None:
            raise OSError(exc.errno, exc.strerror, str(p)) from None  # say which file (ENOSPC has no name)
        raise


def write_text(path: str | os.PathLike[str], text: str, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` through :func:`atomic_writer`."""
    with atomic_writer(path, "w", encoding=encoding) as fh:
        fh.write(text)


def write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` through :func:`atomic_writer`."""
    with atomic_writer(path, "wb") as fh:
        fh.write(data)


def save_figure(fig: Any, path: str | os.PathLike[str], **kwargs: Any) -> None:
    """``fig.savefig`` into ``path`` through :func:`atomic_writer` (format from the suffix)."""
    p = Path(path)
    with atomic_writer(p, "wb") as fh:
        fig.savefig(fh, format=p.suffix.lstrip(".") or "png", **kwargs)


def open_exclusive_replacing(path: str | os.PathLike[str], mode: str = "w", newline: str | None = None) -> IO[Any]:
    """A file, new and empty, already renamed to ``path``, for a file that grows as it goes.

    Created exclusively in the folder and renamed over ``path`` at once (a planted link is
    replaced), then kept open for appending: a reader (or a ``kill -9``) sees what was
    written so far.
    """
    p = Path(path)
    check_output_file(p)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        os.fchmod(fd, FILE_MODE)
        os.replace(tmp, p)
    except BaseException:
        os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    if "b" in mode:
        return os.fdopen(fd, mode)
    return os.fdopen(fd, mode, encoding="utf-8", newline=newline)
