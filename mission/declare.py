"""Declared settings: every configuration field once, with its type, default, unit, range
and one line of doc, and one validator for all of them.

A settings class is a frozen dataclass whose fields are made with `setting(...)`:

    @dataclass(frozen=True)
    class Pipeline(Settings):
        r_l: float = setting(1.5, unit="m", gt=0, doc="ring (centreline) radius")
        r_x: float = setting(0.5, unit="m", gt=0, doc="tube radius, < r_l")

        def rules(self):  # cross-field rules, next to the fields: (field, ok, allowed)
            yield "r_x", self.r_x < self.r_l, f"must be < r_l ({self.r_l})"

Constructing one validates it (`Settings.__post_init__`): a wrong type, a value out of
range or a broken rule raises SettingError naming the field, its value and what is
allowed. `build(cls, table)` reads a parsed TOML table into the class (unknown keys and
wrong types refused, nested tables and arrays of tables by their own classes, errors
prefixed with the table's path); `kernel_type` / `kernel_values` flatten a settings tree
into the named tuple the compiled kernels read; `reference` writes the Markdown reference
of a class's fields, which the README carries.
"""

from __future__ import annotations

import collections
import collections.abc
import dataclasses
import functools
import math
import numbers
import types
import typing
from collections.abc import Iterable, Iterator
from dataclasses import MISSING, dataclass, fields, is_dataclass
from typing import Any

__all__ = ["Settings", "SettingError", "Spec", "build", "kernel_type", "kernel_values",
           "reference", "setting"]


class SettingError(ValueError):
    """A setting is missing, unknown, of the wrong type, out of range or breaks a rule."""


@dataclass(frozen=True)
class Spec:
    """What a field allows and means (kept in its dataclass field metadata)."""

    unit: str = ""
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    choices: tuple[str, ...] | None = None
    doc: str = ""
    key: str | None = None  # its TOML key, when not the field's name
    kernel: bool | str = True  # False: not in the kernel tuple; "index": a choice's index
    finite: bool = True  # numbers must be finite (inf allowed only where False)
    items: type | None = None  # an array of tables: the class of each

    def allowed(self) -> str:
        """What the range allows, in words: '> 0', 'in [0, 1]', 'one of a, b'."""
        if self.choices is not None:
            return f"must be one of {', '.join(self.choices)}"
        lo = self.gt if self.gt is not None else self.ge
        hi = self.lt if self.lt is not None else self.le
        if lo is not None and hi is not None:
            left = "(" if self.gt is not None else "["
            right = ")" if self.lt is not None else "]"
            return f"must be in {left}{lo:g}, {hi:g}{right}"
        if lo is not None:
            return f"must be {'>' if self.gt is not None else '>='} {lo:g}"
        if hi is not None:
            return f"must be {'<' if self.lt is not None else '<='} {hi:g}"
        return ""

    def in_range(self, v: float) -> bool:
        return ((self.ge is None or v >= self.ge) and (self.gt is None or v > self.gt)
                and (self.le is None or v <= self.le) and (self.lt is None or v < self.lt))


def setting(default: Any = MISSING, *, factory: Any = MISSING, unit: str = "",
            ge: float | None = None, gt: float | None = None, le: float | None = None,
            lt: float | None = None, choices: Iterable[str] | None = None, doc: str = "",
            key: str | None = None, kernel: bool | str = True, finite: bool = True,
            items: type | None = None) -> Any:
    """A declared dataclass field (see the module doc)."""
    spec = Spec(unit, ge, gt, le, lt, tuple(choices) if choices is not None else None, doc,
                key, kernel, finite, items)
    kw: dict[str, Any] = {"metadata": {"spec": spec}}
    if factory is not MISSING:
        kw["default_factory"] = factory
    elif default is not MISSING:
        kw["default"] = default
    return dataclasses.field(**kw)


def spec_of(f: dataclasses.Field) -> Spec:
    return f.metadata.get("spec", Spec())


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    """The class's resolved annotations, once per class (resolving them is slow: 4 ms
    of every simulated episode went there). Callers only read the dict."""
    return typing.get_type_hints(cls)


class Settings:
    """Base of the declared settings classes: validated on construction."""

    def __post_init__(self) -> None:
        check(self)

    def rules(self) -> Iterator[tuple[str, bool, str]]:
        """Cross-field rules: (field path, holds, what is allowed). None by default."""
        return iter(())

    def kernel_extra(self) -> dict[str, Any]:
        """Derived values the kernel tuple carries beside the fields (none by default)."""
        return {}


# -- types ----------------------------------------------------------------------------------


def _is_number(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _type_name(tp: Any) -> str:
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    if _is_vec3(tp):
        return "[x, y, z], finite numbers"
    if typing.get_origin(tp) is tuple:
        return "a list"
    if is_dataclass(tp):
        return "a table"
    return str(tp)


def _is_vec3(tp: Any) -> bool:
    return typing.get_origin(tp) is tuple and typing.get_args(tp) == (float, float, float)


def _union(tp: Any) -> tuple[Any, ...]:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return typing.get_args(tp)
    return (tp,)


def _matches(tp: Any, v: Any, spec: Spec) -> bool:
    """Whether v has type tp (ints count as floats; numbers finite unless allowed)."""
    if tp is type(None):
        return v is None
    if tp is bool:
        return isinstance(v, bool)
    if tp is int:
        return isinstance(v, int) and not isinstance(v, bool)
    if tp is float:
        return _is_number(v) and (not spec.finite or math.isfinite(v)) and not math.isnan(v)
    if tp is str:
        return isinstance(v, str)
    if typing.Literal is typing.get_origin(tp):
        return v in typing.get_args(tp)
    if _is_vec3(tp):
        return (isinstance(v, tuple | list) and len(v) == 3
                and all(_is_number(c) and math.isfinite(c) for c in v))
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return isinstance(v, tuple | list) and all(_matches(args[0], x, Spec()) for x in v)
        return (isinstance(v, tuple | list) and len(v) == len(args)
                and all(_matches(a, x, Spec()) for a, x in zip(args, v, strict=True)))
    origin = typing.get_origin(tp)
    if origin is not None:  # Mapping[str, float], dict[...]: the container's type
        return isinstance(v, origin)
    return isinstance(v, tp)


def _coerce(tp: Any, v: Any) -> Any:
    """A TOML value as the field's type: lists become tuples, ints become floats."""
    if tp is float and _is_number(v):
        return float(v)
    if _is_vec3(tp) and isinstance(v, list | tuple):
        return tuple(float(c) if _is_number(c) else c for c in v)
    if typing.get_origin(tp) is tuple and isinstance(v, list | tuple):
        args = typing.get_args(tp)
        inner = args[0] if len(args) == 2 and args[1] is Ellipsis else None
        return tuple(_coerce(inner, x) if inner is not None else x for x in v)
    return v


# -- validation -----------------------------------------------------------------------------


def _fail(name: str, value: Any, allowed: str) -> SettingError:
    return SettingError(f"{name} = {value!r}: {allowed}")


def check_field(name: str, tp: Any, value: Any, spec: Spec) -> None:
    """Type and range of one value (SettingError naming `name`)."""
    options = _union(tp)
    if not any(_matches(t, value, spec) for t in options):
        allowed = " or ".join(_type_name(t) if t is not type(None) else "absent"
                              for t in options)
        limits = spec.allowed().removeprefix("must be ")
        if limits and spec.choices is None:
            allowed += f" {limits}" if limits.startswith("in ") else f", {limits}"
        raise _fail(name, value, f"must be {allowed}")
    if spec.choices is not None and isinstance(value, str) and value not in spec.choices:
        raise _fail(name, value, spec.allowed())
    if _is_number(value) and not spec.in_range(value):
        raise _fail(name, value, spec.allowed())


def check(obj: Any) -> None:
    """Validate a settings object's own fields and rules (nested settings validated
    themselves when they were made)."""
    hints = _hints(type(obj))
    for f in fields(obj):
        check_field(f.name, hints[f.name], getattr(obj, f.name), spec_of(f))
    for name, ok, allowed in obj.rules():
        if not ok:
            value = _get(obj, name)
            whole = is_dataclass(value) or (isinstance(value, tuple) and value
                                            and is_dataclass(value[0]))
            if whole or allowed.startswith("missing"):
                raise SettingError(f"{name}: {allowed}")  # a table, or nothing to show
            raise _fail(name, value, allowed)


def _get(obj: Any, path: str) -> Any:
    """The value at a rule's field path ('r_x', 'safety.takeoff_altitude', 'vehicles[0]')."""
    cur = obj
    for part in path.replace("]", "").split("."):
        name, _, idx = part.partition("[")
        if name and is_dataclass(cur):
            by_key = {toml_key(f): f.name for f in fields(cur)}
            cur = getattr(cur, by_key.get(name, name), None)
        if idx:
            cur = cur[int(idx)]
    return cur


# -- reading TOML tables --------------------------------------------------------------------


def toml_key(f: dataclasses.Field) -> str:
    return spec_of(f).key or f.name


def build(cls: type, data: Any, base: Any = None, prefix: str = "") -> Any:
    """`cls` from a parsed TOML table, on top of `base` (default: the class defaults);
    every refusal names the field with `prefix`."""
    where = prefix.rstrip(".") or "settings"
    if not isinstance(data, dict):
        raise _fail(where, data, "must be a table")
    hints = _hints(cls)
    by_key = {toml_key(f): f for f in fields(cls)}
    for k in data:
        if k not in by_key:
            raise SettingError(f"{prefix}{k}: unknown key (allowed: {', '.join(by_key)})")
    values: dict[str, Any] = {}
    for key, f in by_key.items():
        tp = hints[f.name]
        current = getattr(base, f.name) if base is not None else _default(f)
        if key not in data:
            if current is MISSING:
                raise SettingError(f"{prefix}{key}: missing")
            values[f.name] = current
            continue
        v = data[key]
        spec = spec_of(f)
        sub = next((t for t in _union(tp) if is_dataclass(t)), None)
        if spec.items is not None:
            if not isinstance(v, list):
                raise _fail(f"{prefix}{key}", v, "must be an array of tables")
            values[f.name] = tuple(build(spec.items, x, None, f"{prefix}{key}[{i}].")
                                   for i, x in enumerate(v))
        elif sub is not None and isinstance(v, dict):
            values[f.name] = build(sub, v, current if isinstance(current, sub) else None,
                                   f"{prefix}{key}.")
        else:
            v = _coerce(next((t for t in _union(tp) if _matches(t, _coerce(t, v), spec)),
                             tp), v)
            check_field(f"{prefix}{key}", tp, v, spec)
            values[f.name] = v
    try:
        return cls(**values)
    except SettingError as e:
        raise SettingError(f"{prefix}{e}") from None


def _default(f: dataclasses.Field) -> Any:
    if f.default is not MISSING:
        return f.default
    if f.default_factory is not MISSING:
        return f.default_factory()
    return MISSING


# -- the kernel's flat tuple ----------------------------------------------------------------


def _kernel_items(obj: Any) -> Iterator[tuple[str, Any]]:
    hints = _hints(type(obj))
    for f in fields(obj):
        spec = spec_of(f)
        if spec.kernel is False:
            continue
        v = getattr(obj, f.name)
        if is_dataclass(v):
            yield from _kernel_items(v)
        elif spec.kernel == "index":
            yield f.name, spec.choices.index(v)
        elif _is_vec3(hints[f.name]):
            for axis, c in zip("xyz", v, strict=True):
                yield f"{f.name}_{axis}", float(c)
        elif isinstance(v, bool) or isinstance(v, int):
            yield f.name, v
        else:
            yield f.name, float(v)
    yield from obj.kernel_extra().items()


def kernel_type(example: Any, name: str, module: str) -> type:
    """The named-tuple class of `example`'s kernel values (field names flattened: nested
    settings inline, vectors as name_x/_y/_z, choices as their index)."""
    names = [k for k, _ in _kernel_items(example)]
    dup = sorted({k for k in names if names.count(k) > 1})
    if dup:
        raise TypeError(f"{name}: kernel names declared twice: {', '.join(dup)}")
    return collections.namedtuple(name, names, module=module)


def kernel_values(obj: Any, tuple_type: type) -> Any:
    """`obj` flattened into `tuple_type` (from kernel_type); remembered for the last 256
    settings values (an evaluation flattens the same few thousands of times)."""
    try:
        return _kernel_values_cached(obj, tuple_type)
    except TypeError:  # unhashable settings (a list where a tuple belongs): no cache
        return tuple_type(**dict(_kernel_items(obj)))


@functools.lru_cache(maxsize=256)
def _kernel_values_cached(obj: Any, tuple_type: type) -> Any:
    return tuple_type(**dict(_kernel_items(obj)))


# -- documentation --------------------------------------------------------------------------


def _shown(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, float):
        return "inf" if math.isinf(v) else f"{v:g}"
    if isinstance(v, tuple):
        return "[" + ", ".join(_shown(x) for x in v) + "]"
    if v is None:
        return "-"
    return str(v)


def reference(cls: type, table: str) -> list[str]:
    """Markdown rows (key | default | unit | allowed | meaning) of `cls`'s fields under
    the TOML table `table`; nested tables follow as their own rows."""
    rows, nested = [], []
    hints = _hints(cls)
    for f in fields(cls):
        spec = spec_of(f)
        key = toml_key(f)
        tp = hints[f.name]
        sub = next((t for t in _union(tp) if is_dataclass(t)), None)
        full = f"{table}.{key}" if table else key
        if sub is not None or spec.items is not None:
            nested.append((full, spec.items or sub, spec.items is not None))
            continue
        default = _default(f)
        allowed = spec.allowed().removeprefix("must be ") or " or ".join(
            _type_name(t) for t in _union(tp) if t is not type(None))
        rows.append(f"| `{full}` | {'required' if default is MISSING else _shown(default)} "
                    f"| {spec.unit} | {allowed} | {spec.doc} |")
    for full, sub, array in nested:
        rows += reference(sub, f"{full}[]" if array else full)
    return rows
