"""Settings declared once: typed, defaulted, documented and checked frozen dataclasses.

A section of settings is a frozen dataclass whose fields are made with ``setting``::

    @dataclass(frozen=True)
    class WireConfig:
        latency_s: float = setting(0.0, "fixed delay before a frame competes for the bus",
                                   check=nonnegative)

        def __post_init__(self) -> None:
            validate(self)

``validate`` coerces each field to its annotation (an int where a float is declared, a list
where a tuple is) and runs its ``check``; a wrong value raises ``SettingError`` naming the
field. Everything else is a view of those declarations: ``from_mapping`` builds a section
(nested sections included) from a TOML or JSON mapping, ``to_mapping`` writes one back,
``with_value`` changes one field by its dotted path, ``leaves`` lists every field with its
path, and ``nodekit.cli.add_setting_option`` turns a field into a command-line option. The
error of each names the field by its path (``ecu.period_s``); ``locate`` finds the line a
path was written on in a TOML file, so a caller can say ``FILE:LINE: ecu.period_s: ...``.

Only the standard library is used: the node processes read their settings with it too.
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
import math
import re
import tomllib
import types
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any, Union, get_args, get_origin, get_type_hints

__all__ = [
    "MAX_SECONDS",
    "MAX_TOML_DEPTH",
    "MIN_PERIOD_S",
    "nesting_depth",
    "NONE",
    "SettingError",
    "at_least",
    "describe",
    "dump_toml",
    "finite",
    "from_mapping",
    "is_section",
    "leaves",
    "locate",
    "nonnegative",
    "parse_text",
    "period",
    "positive",
    "probability",
    "read_toml",
    "setting",
    "to_mapping",
    "validate",
    "value_at",
    "value_hint",
    "whole",
    "with_value",
]

#: The shortest period a node may run at: one 8-byte CAN frame alone takes about 111 us at
#: 1 Mbit/s, so anything faster is a typo, and it would make a run of seconds last hours.
MIN_PERIOD_S = 1e-5


def period(value: float) -> float:
    """A check: a node's period, at least ``MIN_PERIOD_S``."""
    return at_least(MIN_PERIOD_S, " s")(value)


#: The longest time any setting in seconds (a field named ``*_s``) may hold: the nodes
#: keep their schedules in whole nanoseconds (numpy's int64 ends at 9.2e9 s), and a
#: billion seconds (32 years) is past any bench run; 1e308 s is not even a nanosecond count.
MAX_SECONDS = 1e9


#: How a file spells ``None`` for an optional field whose default is not ``None`` (TOML has
#: no null).
NONE = "none"


class SettingError(ValueError):
    """A setting that is wrong: ``path`` is the field's dotted path (``ecu.period_s``),
    ``reason`` what is wrong with it. ``str()`` is ``"PATH: REASON"``."""

    def __init__(self, path: str, reason: str) -> None:
        super().__init__(f"{path}: {reason}" if path else reason)
        self.path = path
        self.reason = reason

    def under(self, prefix: str) -> SettingError:
        """The same error for the field seen from the section above (``prefix.path``)."""
        return SettingError(f"{prefix}.{self.path}" if self.path else prefix, self.reason)


Check = Callable[[Any], Any]


def setting(
    default: Any = dataclasses.MISSING,
    doc: str = "",
    *,
    check: Check | None = None,
    factory: Callable[[], Any] | None = None,
    parse: Check | None = None,
    show: Callable[[Any], Any] | None = None,
    keyed: bool = False,
) -> Any:
    """A dataclass field with its documentation and its check.

    ``check(value)`` returns the value to keep (normalised) or raises ``ValueError`` saying
    what is wrong (without the field's name: the error adds it). ``parse(raw)`` turns what
    a file or an option holds (a string, a list) into the field's type before the type is
    checked; ``show(value)`` is its inverse, for ``to_mapping``. ``factory`` for a mutable
    or nested default. ``keyed``: the field holds ``(name, value)`` pairs (a table in a
    file), and a path may name one of them: ``dbc.resolutions.Level``."""
    metadata = {"doc": doc, "check": check, "parse": parse, "show": show, "keyed": keyed}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


# -- checks (each says what is wrong; the field's path is added by the caller) ----------------


def finite(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError(f"must be a finite number, got {value!r}")
    return value


def positive(value: float) -> float:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"must be a finite number > 0, got {value!r}")
    return value


def nonnegative(value: float) -> float:
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"must be a finite number >= 0, got {value!r}")
    return value


def probability(value: float) -> float:
    if not (math.isfinite(value) and 0 <= value < 1):
        raise ValueError(f"must be a probability in [0, 1), got {value!r}")
    return value


def at_least(low: float, unit: str = "") -> Check:
    """A check: finite and ``>= low``."""

    def check(value: float) -> float:
        if not (math.isfinite(value) and value >= low):
            raise ValueError(f"must be at least {low:g}{unit}, got {value!r}")
        return value

    return check


def whole(low: int, high: int | None = None) -> Check:
    """A check: a whole number in ``[low, high]``."""

    def check(value: int) -> int:
        if value < low or (high is not None and value > high):
            span = f"from {low} to {high}" if high is not None else f">= {low}"
            raise ValueError(f"must be a whole number {span}, got {value!r}")
        return value

    return check


# -- types ----------------------------------------------------------------------------------


_HINTS: dict[Any, dict[str, Any]] = {}
_FIELDS: dict[Any, tuple[dataclasses.Field[Any], ...]] = {}


def _hints(cls: Any) -> dict[str, Any]:
    """The resolved annotations of a section (cached: sections are classes)."""
    if cls not in _HINTS:
        _HINTS[cls] = get_type_hints(cls)
    return _HINTS[cls]


def _fields(cls: Any) -> tuple[dataclasses.Field[Any], ...]:
    if cls not in _FIELDS:
        _FIELDS[cls] = dataclasses.fields(cls)
    return _FIELDS[cls]


def is_section(hint: Any) -> bool:
    """``hint`` is a section (a dataclass type)."""
    return isinstance(hint, type) and dataclasses.is_dataclass(hint)


def _optional(hint: Any) -> tuple[bool, Any]:
    """(is ``X | None``, ``X``)."""
    if get_origin(hint) in (Union, types.UnionType):
        args = [a for a in get_args(hint) if a is not type(None)]
        if len(args) != len(get_args(hint)):
            return True, args[0] if len(args) == 1 else Union[tuple(args)]  # noqa: UP007
    return False, hint


def describe(hint: Any) -> str:
    """What a value of type ``hint`` looks like, for an error or a ``--help``."""
    optional, inner = _optional(hint)
    if optional:
        return f'{describe(inner)} or "{NONE}"'
    origin, args = get_origin(inner), get_args(inner)
    if origin in (Union, types.UnionType):
        return " or ".join(describe(a) for a in args)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of ({describe(args[0])})"
        return (
            f"a list of {len(args)} numbers"
            if set(args) == {float}
            else f"a list of {len(args)} ({', '.join(describe(a) for a in args)})"
        )
    if origin is dict:
        return f"a table of {describe(args[1])}"
    if isinstance(inner, type) and issubclass(inner, enum.Enum):
        return " or ".join(repr(m.value) for m in inner)
    if is_section(inner):
        return "a table"
    return {float: "a number", int: "a whole number", bool: "true or false", str: "a string"}.get(
        inner, getattr(inner, "__name__", str(inner))
    )


class _Mismatch(Exception):
    pass


def _coerce(value: Any, hint: Any) -> Any:
    """``value`` as the type ``hint`` says (ints become floats, lists tuples, strings enum
    members), or ``_Mismatch``. Sections are left to the caller."""
    optional, inner = _optional(hint)
    if value is None or (optional and value == NONE):
        if optional:
            return None
        raise _Mismatch
    origin = get_origin(inner)
    if origin in (Union, types.UnionType):
        for option in get_args(inner):
            try:
                return _coerce(value, option)
            except _Mismatch:
                pass
        raise _Mismatch
    if origin in (tuple, dict):
        return _coerce_container(value, origin, get_args(inner))
    return _coerce_scalar(value, inner)


def _coerce_container(value: Any, origin: Any, args: tuple[Any, ...]) -> Any:
    """A list as a tuple (``tuple[X, ...]`` or a fixed length), a table as a dict."""
    if origin is dict:
        if not isinstance(value, Mapping):
            raise _Mismatch
        return {_coerce(k, args[0]): _coerce(v, args[1]) for k, v in value.items()}
    if not isinstance(value, list | tuple):
        raise _Mismatch
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(_coerce(v, args[0]) for v in value)
    if len(value) != len(args):
        raise _Mismatch
    return tuple(_coerce(v, a) for v, a in zip(value, args, strict=True))


def _coerce_scalar(value: Any, inner: Any) -> Any:
    """A number, a flag, a string or an enum member (from its value); a bool is no number."""
    number = isinstance(value, int | float) and not isinstance(value, bool)
    if inner is float and number:
        return float(value)
    if inner is int and number and isinstance(value, int):
        return value
    if inner in (bool, str) and isinstance(value, inner):
        return value
    if isinstance(inner, type) and issubclass(inner, enum.Enum):
        try:
            return inner(value)
        except ValueError:
            raise _Mismatch from None
    if (
        isinstance(inner, type)
        and inner not in (float, int, bool, str)
        and isinstance(value, inner)
    ):
        return value
    raise _Mismatch


def _checked(cls: type, f: dataclasses.Field[Any], value: Any) -> Any:
    """One field's value coerced, parsed and checked; ``SettingError`` naming it."""
    hint = _hints(cls)[f.name]
    parse = f.metadata.get("parse")
    if parse is not None and value is not None and not (_optional(hint)[0] and value == NONE):
        try:
            value = parse(value)
        except ValueError as err:
            raise SettingError(f.name, str(err)) from None
    if is_section(_optional(hint)[1]):
        inner = _optional(hint)[1]
        if value is None and _optional(hint)[0]:
            return None
        if isinstance(value, inner):
            return value
        raise SettingError(f.name, f"expected {describe(hint)}, got {value!r}")
    try:
        value = _coerce(value, hint)
    except _Mismatch:
        raise SettingError(f.name, f"expected {describe(hint)}, got {value!r}") from None
    # Before the field's own check, which may compute the time in nanoseconds.
    if (
        f.name.endswith("_s")
        and isinstance(value, int | float)
        and not isinstance(value, bool)
        and math.isfinite(value)
        and abs(value) > MAX_SECONDS
    ):
        raise SettingError(
            f.name,
            f"must be at most {MAX_SECONDS:g} s (times are whole nanoseconds), got {value!r}",
        )
    check = f.metadata.get("check")
    if check is not None and value is not None:
        try:
            value = check(value)
        except ValueError as err:
            raise SettingError(f.name, str(err)) from None
    return value


def validate(obj: Any) -> None:
    """Coerce and check every field of the frozen dataclass ``obj`` in place (call it from
    ``__post_init__``): a ``SettingError`` names the first wrong field."""
    cls = type(obj)
    for f in _fields(cls):
        value = getattr(obj, f.name)
        new = _checked(cls, f, value)
        if new is not value:
            object.__setattr__(obj, f.name, new)


# -- views ----------------------------------------------------------------------------------


def _nearest(name: str, names: list[str]) -> str:
    close = difflib.get_close_matches(name, names, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def from_mapping(cls: type, data: Mapping[str, Any], *, base: Any = None) -> Any:
    """A section of type ``cls`` from a mapping (a TOML or JSON table): nested tables make
    nested sections, missing keys keep ``base``'s values (default: the declared defaults).
    ``SettingError`` names the path of an unknown key (with the nearest valid one), a value
    of the wrong type, or one out of range."""
    if not isinstance(data, Mapping):
        raise SettingError("", f"expected a table, got {data!r}")
    names = [f.name for f in _fields(cls)]
    for key in data:
        if key not in names:
            raise SettingError(str(key), f"unknown setting{_nearest(str(key), names)}")
    values: dict[str, Any] = {}
    for f in _fields(cls):
        if f.name not in data:
            continue
        raw = data[f.name]
        optional, inner = _optional(_hints(cls)[f.name])
        if is_section(inner) and isinstance(raw, Mapping):
            start = getattr(base, f.name, None) if base is not None else None
            try:
                values[f.name] = from_mapping(inner, raw, base=start)
            except SettingError as err:
                raise err.under(f.name) from None
        else:
            values[f.name] = raw
    try:
        if base is not None:
            return dataclasses.replace(base, **values)
        return cls(**values)
    except SettingError:
        raise
    except TypeError as err:  # a required field missing
        raise SettingError("", str(err)) from None


def to_mapping(obj: Any, *, json: bool = False) -> dict[str, Any]:
    """The section ``obj`` as a mapping that ``from_mapping`` reads back: nested sections as
    tables, tuples as lists, enums as their values. ``None``: left out where it is the
    default, else ``"none"`` (TOML has no null); with ``json``, ``None`` stays ``None``."""
    out: dict[str, Any] = {}
    for f in _fields(type(obj)):
        value = getattr(obj, f.name)
        if value is None:
            if json:
                out[f.name] = None
            elif _default(f) is not None:
                out[f.name] = NONE
            continue
        show = f.metadata.get("show")
        if show is not None:
            value = show(value)
        out[f.name] = _plain(value, json)
    return out


def _plain(value: Any, json: bool) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return to_mapping(value, json=json)
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, tuple | list):
        return [_plain(v, json) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v, json) for k, v in value.items()}
    return value


def _default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def leaves(cls: type, prefix: str = "") -> Iterator[tuple[str, type, dataclasses.Field[Any]]]:
    """(dotted path, owning section, field) of every setting below ``cls``, in order."""
    for f in _fields(cls):
        inner = _optional(_hints(cls)[f.name])[1]
        path = f"{prefix}{f.name}"
        if is_section(inner):
            yield from leaves(inner, f"{path}.")
        else:
            yield path, cls, f


def field_at(cls: type, path: str) -> tuple[type, dataclasses.Field[Any]]:
    """The (section, field) a dotted path names; ``SettingError`` for an unknown one."""
    head, dot, rest = path.partition(".")
    names = [f.name for f in _fields(cls)]
    if head not in names:
        raise SettingError(path, f"unknown setting{_nearest(head, names)}")
    f = next(f for f in _fields(cls) if f.name == head)
    inner = _optional(_hints(cls)[head])[1]
    if not dot or (f.metadata.get("keyed") and "." not in rest):
        return cls, f
    if not is_section(inner):
        raise SettingError(path, f"{head} is not a table")
    try:
        return field_at(inner, rest)
    except SettingError as err:
        raise err.under(head) from None


def with_value(obj: Any, path: str, value: Any) -> Any:
    """``obj`` with the field at dotted ``path`` set to ``value`` (as a file or an option
    holds it: coerced and checked). An optional section that is ``None`` starts from its
    defaults. ``SettingError`` names the path."""
    head, dot, rest = path.partition(".")
    cls = type(obj)
    names = [f.name for f in _fields(cls)]
    if head not in names:
        raise SettingError(path, f"unknown setting{_nearest(head, names)}")
    if not dot:
        try:
            return dataclasses.replace(obj, **{head: value})
        except SettingError as err:
            raise (err if err.path == head else err.under(head)) from None
    field = next(f for f in _fields(cls) if f.name == head)
    if field.metadata.get("keyed") and "." not in rest:
        return _with_key(obj, field, rest, value)
    inner = _optional(_hints(cls)[head])[1]
    if not is_section(inner):
        raise SettingError(path, f"{head} is not a table")
    current = getattr(obj, head)
    if current is None:
        try:
            current = inner()
        except TypeError:  # a table with required fields: it is set whole, not field by field
            raise SettingError(path, f"{head} is none here: set the whole table") from None
    try:
        new = with_value(current, rest, value)
    except SettingError as err:
        raise err.under(head) from None
    return dataclasses.replace(obj, **{head: new})


def _key_hint(cls: Any, f: dataclasses.Field[Any]) -> Any:
    """The type of one value of a keyed field (``tuple[tuple[str, X], ...]``: ``X``)."""
    return get_args(get_args(_optional(_hints(cls)[f.name])[1])[0])[1]


def _with_key(obj: Any, f: dataclasses.Field[Any], key: str, value: Any) -> Any:
    """``obj`` with one pair of the keyed field ``f`` set (added, or replaced in place)."""
    path = f"{f.name}.{key}"
    hint = _key_hint(type(obj), f)
    try:
        value = _coerce(value, hint)
    except _Mismatch:
        raise SettingError(path, f"expected {describe(hint)}, got {value!r}") from None
    pairs = {**dict(getattr(obj, f.name)), key: value}
    try:
        return dataclasses.replace(obj, **{f.name: pairs})
    except SettingError as err:
        raise SettingError(path, err.reason) from None


def value_hint(cls: type, path: str) -> Any:
    """The type of what a dotted path names: the field's, or one value of a keyed field."""
    owner, f = field_at(cls, path)
    if f.metadata.get("keyed") and not path.endswith(f.name):
        return _key_hint(owner, f)
    return _hints(owner)[f.name]


def value_at(obj: Any, path: str) -> Any:
    """The value a dotted path names in ``obj`` (None inside an optional section that is
    off, or for a key a keyed field does not hold)."""
    head, dot, rest = path.partition(".")
    value = getattr(obj, head)
    if not dot or value is None:
        return value
    f = next(f for f in _fields(type(obj)) if f.name == head)
    if f.metadata.get("keyed"):
        return dict(value).get(rest)
    return value_at(value, rest)


def parse_text(hint: Any, text: str) -> Any:
    """A command-line string as a value of type ``hint``: a number, ``true``/``false``, a
    comma-separated list for a tuple, ``none`` for an optional field; other strings as
    they are. ``ValueError`` says what was expected."""
    optional, inner = _optional(hint)
    t = text.strip()
    if optional and t.lower() == NONE:
        return None
    origin, args = get_origin(inner), get_args(inner)
    try:
        if origin is tuple:
            parts = t.split(",")
            if len(args) == 2 and args[1] is Ellipsis:  # tuple[X, ...]: any length
                return tuple(parse_text(args[0], p) for p in parts)
            if len(parts) != len(args):
                raise ValueError
            return tuple(parse_text(a, p) for a, p in zip(args, parts, strict=True))
        if inner is float:
            return float(t)
        if inner is int:
            return int(t)
        if inner is bool:
            if t.lower() in ("true", "yes", "1", "on"):
                return True
            if t.lower() in ("false", "no", "0", "off"):
                return False
            raise ValueError
    except ValueError:
        return _bad(hint, text)
    return t


def _bad(hint: Any, text: str) -> Any:
    raise ValueError(f"expected {describe(hint)}, got {text!r}")


# -- TOML files -----------------------------------------------------------------------------


#: How deep a settings file may nest tables and arrays. The deepest setting
#: (``ecu.monitors.tank_model.area_m2``, a sweep's ``[grid]`` list of one) is 5 levels;
#: thousands of levels would exhaust Python's recursion in ``tomllib`` and in every walk.
MAX_TOML_DEPTH = 32


def nesting_depth(data: Any) -> int:
    """How deeply ``data`` nests dicts and lists (a scalar: 0), without recursion."""
    deepest, todo = 0, [(data, 0)]
    while todo:
        value, depth = todo.pop()
        if isinstance(value, dict):
            items = list(value.values())
        elif isinstance(value, list):
            items = value
        else:
            continue
        deepest = max(deepest, depth + 1)
        if deepest > MAX_TOML_DEPTH:
            break
        todo.extend((v, depth + 1) for v in items)
    return deepest


def read_toml(path: str | Path) -> tuple[dict[str, Any], str]:
    """A TOML file as a dict, and its text (for ``locate``); ``SettingError`` (path "")
    saying the file and what is wrong (nested deeper than ``MAX_TOML_DEPTH`` included)."""
    path = Path(path)
    too_deep = SettingError(
        "", f"{path}: nests tables or arrays more than {MAX_TOML_DEPTH} levels deep"
    )
    try:
        text = path.read_text(encoding="utf-8")
        data = tomllib.loads(text)
    except OSError as err:
        raise SettingError("", f"{path}: cannot read: {err.strerror}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise SettingError("", f"{path}: not a TOML file: {err}") from None
    except RecursionError:  # tomllib parses nested inline tables and arrays recursively
        raise too_deep from None
    if nesting_depth(data) > MAX_TOML_DEPTH:
        raise too_deep
    return data, text


_HEADER = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-.\"' ]+?)\s*=")


def _key_parts(text: str) -> list[str]:
    return [p.strip().strip("\"'") for p in text.split(".")]


def locate(text: str, path: str) -> int | None:
    """The line (1-based) of ``text`` (a TOML file) where the dotted ``path`` is set, or
    the line of the table that holds it, or None. A heuristic for messages, not a parser:
    it reads ``[table]`` headers and ``key =`` lines."""
    want = path.split(".")
    table: list[str] = []
    best: int | None = None
    for n, line in enumerate(text.splitlines(), 1):
        header = _HEADER.match(line)
        if header:
            table = _key_parts(header.group(1))
            if table == want[: len(table)] and best is None:
                best = n
            continue
        key = _KEY.match(line)
        if key:
            full = table + _key_parts(key.group(1))
            if full == want:
                return n
            if full == want[: len(full)] and best is None:
                best = n
    return best


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"no TOML for {value!r}")


def _toml_key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else _toml_value(key)


def dump_toml(
    data: Mapping[str, Any], *, comments: Mapping[str, str] | None = None, prefix: str = ""
) -> str:
    """``data`` (a mapping of scalars, lists and mappings) as TOML text that ``tomllib``
    reads back to the same values: every mapping is a table of its own, floats are written
    with ``repr`` so they read back exactly. ``comments``: a comment line above a table, by
    its dotted name."""
    comments = comments or {}
    lines = [
        f"{_toml_key(k)} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, Mapping)
    ]
    for k, v in data.items():
        if not isinstance(v, Mapping):
            continue
        name = f"{prefix}{_toml_key(k)}"
        if lines:
            lines.append("")
        if name in comments:
            lines.append(f"# {comments[name]}")
        lines.append(f"[{name}]")
        body = dump_toml(v, comments=comments, prefix=f"{name}.").rstrip("\n")
        if body:
            lines.append(body)
    return "\n".join(lines) + "\n"
