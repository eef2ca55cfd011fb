"""One TOML schema helper for every configuration file: scenarios, campaigns, training configs.

Every file the user writes is read and checked by the same code, so the messages are the
same everywhere: one line ``FILE: LOCATION: WHAT`` (:class:`SchemaError`), where LOCATION
is the dotted key (``sim.control_rate_hz``, ``command[1].f0_hz``). What is refused:

* a file larger than ``max_bytes``, with a NUL byte, a UTF-16/32 byte-order mark, bytes that
  are not UTF-8, or invalid TOML (:func:`read_toml`);
* tables and arrays nested more than :data:`MAX_NESTING` deep, arrays of more than
  :data:`MAX_ARRAY_ITEMS` items, strings of more than :data:`MAX_STRING_CHARS` characters
  (:func:`check_shape`, iterative: a hostile file costs neither memory nor recursion);
* an unknown key, reported as itself with the closest known key suggested ("did you mean");
* a wrong type (an int is accepted for a float, a bool never for a number), an integer too
  large for a float, NaN or +-inf in any number, a value outside its range
  (:meth:`Table.get`, :meth:`Table.vector`);
* for a dataclass loaded from a table (:func:`dataclass_from_table`), the same, with each
  field's type taken from its default value.

Each loader passes its own exception class (a subclass of :class:`SchemaError`, or any
exception taking one message), so a command can catch the error of its own file type.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sitl_bridge.fileio import FileRefusedError, read_regular

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: Largest configuration file read, bytes.
MAX_FILE_BYTES = 1 << 20
#: Deepest nesting of tables and arrays (a scenario needs 3: command -> steps -> pair).
MAX_NESTING = 8
#: Most items in one array (a 1 kHz step list of an hour would be 3.6 M: use a sweep).
MAX_ARRAY_ITEMS = 10_000
#: Longest string value, characters.
MAX_STRING_CHARS = 4096
#: Longest key echoed in a message, characters.
MAX_KEY_CHARS = 40

REQUIRED: Any = ...
"""Default of :meth:`Table.get` for a key that must be present."""


class SchemaError(ValueError):
    """A configuration file is malformed; the message is one line naming file and key."""

    def __init__(self, message: str) -> None:
        super().__init__(one_line(message))


ErrorType = Callable[[str], Exception]


def one_line(message: str) -> str:
    """``message`` with line breaks (and the blanks around them) folded to single spaces."""
    message = str(message)
    return " ".join(message.split()) if ("\n" in message or "\r" in message) else message


def short(v: Any, limit: int = 60) -> str:
    """repr of a value for a message, cut to ``limit`` characters."""
    r = repr(v)
    return r if len(r) <= limit else r[: limit - 3] + "..."


def is_real(x: Any) -> bool:
    """An int or float (not a bool), finite or not."""
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def is_number(x: Any) -> bool:
    """A finite int or float (not a bool) that fits a float."""
    if not is_real(x):
        return False
    try:
        return math.isfinite(float(x))
    except OverflowError:
        return False


def type_name(kind: type | tuple) -> str:
    """``float`` or ``int/float``: the name of a type or types in a message."""
    return kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)


def read_toml(path: Path, src: str, error: ErrorType = SchemaError, what: str = "file", max_bytes: int = MAX_FILE_BYTES) -> dict:
    """A TOML file's document, refusing files that are too large, binary or not UTF-8.

    Parameters
    ----------
    path : Path
    src : str
        How messages name the file.
    error : exception class
        Raised with the one-line message.
    what : str
        What the file should be, for messages ("scenario", "campaign file").
    max_bytes : int
        Largest file read, bytes.
    """
    try:
        # a regular file only (a FIFO would hang the read, /dev/zero never end), checked on the descriptor
        raw = read_regular(path, max_bytes)
    except FileRefusedError as exc:
        if "larger than" in str(exc):
            raise error(f"{src}: file larger than {max_bytes} bytes: not a {what}") from None
        raise error(f"{src}: not a {what}: {exc}") from None
    except OSError as exc:
        raise error(f"{src}: cannot read {what}: {exc.strerror or exc}") from None
    if raw[:2] in (b"\xff\xfe", b"\xfe\xff"):
        raise error(f"{src}: not UTF-8 text (UTF-16/32 byte-order mark): save the file as UTF-8")
    nul = raw.find(b"\0")
    if nul >= 0:
        raise error(f"{src}: binary file (NUL byte at offset {nul}): not a {what}")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{src}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{src}: invalid TOML: {exc}") from None
    except RecursionError:
        raise error(f"{src}: invalid TOML: nested too deeply") from None
    return data


def check_shape(data: Any, src: str, error: ErrorType = SchemaError) -> None:
    """Refuse deep nesting, huge arrays and huge strings (iteratively: no recursion)."""
    stack: list[tuple[Any, str, int]] = [(data, "", 0)]
    while stack:
        v, where, depth = stack.pop()
        loc = where or "top level"
        if isinstance(v, dict):
            if depth >= MAX_NESTING:
                raise error(f"{src}: {loc}: nested deeper than {MAX_NESTING} levels")
            for k, x in v.items():
                stack.append((x, f"{where}.{k}" if where else str(k), depth + 1))
        elif isinstance(v, list):
            if depth >= MAX_NESTING:
                raise error(f"{src}: {loc}: nested deeper than {MAX_NESTING} levels")
            if len(v) > MAX_ARRAY_ITEMS:
                raise error(f"{src}: {loc}: array of {len(v)} items (at most {MAX_ARRAY_ITEMS})")
            for i, x in enumerate(v):
                stack.append((x, f"{where}[{i}]", depth + 1))
        elif isinstance(v, str) and len(v) > MAX_STRING_CHARS:
            raise error(f"{src}: {loc}: string of {len(v)} characters (at most {MAX_STRING_CHARS})")


def unknown_key_hint(key: str, known: tuple[str, ...] | list[str]) -> str:
    """``unknown key (did you mean 'x'?)`` or ``unknown key (known: a, b, ...)``."""
    close = difflib.get_close_matches(key, list(known), n=1, cutoff=0.6)
    return "unknown key" + (f" (did you mean {close[0]!r}?)" if close else f" (known: {', '.join(known)})")


class Table:
    """Typed access to one TOML table with a fixed set of known keys.

    Unknown keys are refused at once, before any key is read, so that a misspelt key is
    reported as itself (with the closest known key suggested) rather than as the key it
    replaced being missing.

    Parameters
    ----------
    data : Any
        The table (anything else is an error: "expected a table").
    where : str
        Its location in the document ("" for the top level, ``sim``, ``command[0]``).
    src : str
        The file, as messages name it.
    known : tuple of str
        The keys the table may hold.
    error : exception class
        Raised with the one-line message.
    """

    def __init__(self, data: Any, where: str, src: str, known: tuple[str, ...], error: ErrorType = SchemaError) -> None:
        self.where, self.src, self.known, self.error = where, src, tuple(known), error
        if not isinstance(data, dict):
            raise error(f"{src}: {where or 'top level'}: expected a table, got {type(data).__name__}")
        self.data = data
        unknown = [k for k in data if k not in self.known]
        if unknown:
            key = str(unknown[0])
            raise self.err(
                key if len(key) <= MAX_KEY_CHARS else key[: MAX_KEY_CHARS - 3] + "...", unknown_key_hint(key, self.known)
            )

    def location(self, key: str) -> str:
        """The dotted location of ``key`` (``sim.control_rate_hz``)."""
        return f"{self.where}.{key}" if self.where and key else (self.where or key or "top level")

    def err(self, key: str, msg: str) -> Exception:
        """The error naming file and key (to raise)."""
        return self.error(f"{self.src}: {self.location(key)}: {msg}")

    def __contains__(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = None) -> Any:
        """The value as written (no check), or ``default``."""
        assert key in self.known, f"schema bug: {key!r} not declared for {self.where or 'top level'}"
        return self.data.get(key, default)

    def get(self, key: str, kind: type | tuple, default: Any = REQUIRED, check: Callable | None = None, msg: str = "") -> Any:
        """The value of ``key``, checked.

        Parameters
        ----------
        key : str
        kind : type or tuple of types
            ``float`` accepts an int (converted; one too large for a float is an error);
            a bool is never a number. Floats must be finite.
        default : Any
            Returned when the key is absent (:data:`REQUIRED`: absence is an error). Not
            checked.
        check : callable, optional
            A predicate on the value; False raises ``msg (got VALUE)``.
        msg : str
            What ``check`` wants ("must be in 0..40").
        """
        assert key in self.known, f"schema bug: {key!r} not declared for {self.where or 'top level'}"
        if key not in self.data:
            if default is REQUIRED:
                raise self.err(key, "required key is missing")
            return default
        v = self.data[key]
        if kind is float and isinstance(v, int) and not isinstance(v, bool):
            try:
                v = float(v)
            except OverflowError:
                raise self.err(key, f"number too large ({len(str(abs(v)))} digits)") from None
        if not isinstance(v, kind) or (isinstance(v, bool) and kind is not bool):
            raise self.err(key, f"expected {type_name(kind)}, got {type(v).__name__} {short(v)}")
        if isinstance(v, float) and not math.isfinite(v):
            raise self.err(key, f"must be finite, got {v!r}")
        if check is not None and not check(v):
            raise self.err(key, f"{msg} (got {short(v)})")
        return v

    def vector(self, key: str, n: int = 3, default: Any = REQUIRED) -> tuple[float, ...]:
        """``n`` finite numbers (a TOML array), as floats."""
        v = self.get(key, list, default)
        if not (isinstance(v, (list, tuple)) and len(v) == n and all(is_real(x) for x in v)):
            raise self.err(key, f"expected {n} numbers, got {short(v)}")
        if not all(is_number(x) for x in v):
            raise self.err(key, f"every component must be finite, got {short(v)}")
        return tuple(float(x) for x in v)

    def table(self, key: str, known: tuple[str, ...]) -> Table:
        """The sub-table ``key`` (empty when absent) as a :class:`Table`."""
        return Table(self.get(key, dict, {}), self.location(key) if self.where else key, self.src, known, self.error)

    def tables(self, key: str, known: tuple[str, ...]) -> list[Table]:
        """The array of tables ``key`` (``[[key]]``, empty when absent), one :class:`Table` each."""
        base = self.location(key) if self.where else key
        return [Table(d, f"{base}[{i}]", self.src, known, self.error) for i, d in enumerate(self.get(key, list, []))]


Checks = dict[str, tuple[Callable[[Any], bool], str]]


def dataclass_from_table(
    defaults: Any, table: Table, checks: Checks | None = None, nested: dict[str, Checks] | None = None
) -> Any:
    """A copy of dataclass instance ``defaults`` with a table's values.

    A field's type is its default's: bool, int, float (an int is accepted), str, a tuple
    (from an array; nested arrays become tuples; items must be finite numbers or strings, of
    the default's item kind when the default has items) or a dataclass (from a sub-table,
    loaded the same way). ``checks`` maps a field to ``(predicate, message)``, ``nested``
    maps a dataclass field to its own checks. A ``ValueError`` or ``TypeError`` of the
    dataclass's own ``__post_init__`` becomes the table's error, naming the file.
    """
    checks = checks or {}
    nested = nested or {}
    kw: dict[str, Any] = {}
    for key in table.data:
        ref = getattr(defaults, key)
        check, msg = checks.get(key, (None, ""))
        if dataclasses.is_dataclass(ref):
            sub = table.table(key, tuple(f.name for f in dataclasses.fields(ref)))
            kw[key] = dataclass_from_table(ref, sub, nested.get(key))
        elif isinstance(ref, bool):
            kw[key] = table.get(key, bool, check=check, msg=msg)
        elif isinstance(ref, int):
            kw[key] = table.get(key, int, check=check, msg=msg)
        elif isinstance(ref, float):
            kw[key] = table.get(key, float, check=check, msg=msg)
        elif isinstance(ref, str):
            kw[key] = table.get(key, str, check=check, msg=msg)
        elif isinstance(ref, tuple):
            kw[key] = _tuple_value(table, key, ref, check, msg)
        else:  # pragma: no cover - a field type this helper does not know is a schema bug
            raise TypeError(f"schema bug: field {key!r} of type {type(ref).__name__}")
    try:
        return dataclasses.replace(defaults, **kw)
    except (TypeError, ValueError) as exc:
        where = f"{table.where}: " if table.where else ""
        raise table.error(f"{table.src}: {where}{exc}") from None


def _item_kind(x: Any) -> str:
    if isinstance(x, str):
        return "string"
    if isinstance(x, (list, tuple)):
        return "array"
    if isinstance(x, int) and not isinstance(x, bool):
        return "integer"
    return "number"


def _tuple_value(table: Table, key: str, ref: tuple, check: Callable | None, msg: str) -> tuple:
    v = table.get(key, list)
    want = _item_kind(ref[0]) if ref else None
    out = []
    for i, x in enumerate(v):
        kind = _item_kind(x)
        if isinstance(x, list):
            if want == "array" and len(x) != len(ref[0]):
                raise table.err(key, f"item {i} must be an array of {len(ref[0])} numbers, got {short(x)}")
            if not all(is_real(y) for y in x):
                raise table.err(key, f"item {i} must be an array of numbers, got {short(x)}")
            if not all(is_number(y) for y in x):
                raise table.err(key, f"item {i} must be finite, got {short(x)}")
            x = tuple(x)
        elif is_real(x):
            if not is_number(x):
                raise table.err(key, f"item {i} must be finite, got {short(x)}")
        elif not isinstance(x, str):
            raise table.err(key, f"item {i} must be a number or a string, got {type(x).__name__} {short(x)}")
        if want is not None and kind != want and not (want == "number" and kind == "integer"):
            raise table.err(key, f"item {i} must be {'an' if want[0] in 'ai' else 'a'} {want}, got {short(x)}")
        out.append(x)
    value = tuple(out)
    if check is not None and not check(value):
        raise table.err(key, f"{msg} (got {short(list(v))})")
    return value
