"""Typed, versioned msgpack encoding for frozen message dataclasses, with validation on both ends.

A message class declares its schema name and version and annotates each field; `spec()` adds a
unit, a range and a length limit. `encode` refuses to put an invalid value on the wire and
`decode` refuses to hand one to a service: both raise a typed error whose `reason` is a short,
stable label used in the rejection metric.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from collections.abc import Callable, Mapping
from typing import Any, ClassVar, Literal, TypeVar, get_args, get_origin

import msgpack

# Wire keys reserved for the envelope; field names never start with an underscore.
SCHEMA_KEY = "_s"
VERSION_KEY = "_v"

# A decoder never allocates more than this for one message (a 640x480 raw frame is 0.9 MiB).
MAX_MESSAGE_BYTES = 64 * 1024 * 1024


class WireError(ValueError):
    """A message could not be encoded or decoded. `reason` is a short label for metrics."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


class DecodeError(WireError):
    """Bytes from the bus are not a valid message of the expected type."""


class EncodeError(WireError):
    """A message built by a service is invalid (e.g. NaN in a physical field); it is not sent."""


def spec(
    default: Any = dataclasses.MISSING,
    *,
    unit: str = "",
    ge: float | None = None,
    le: float | None = None,
    max_len: int | None = None,
    finite: bool = True,
    doc: str = "",
) -> Any:
    """A dataclass field with its unit, inclusive range, length limit and finiteness rule."""
    meta = {"unit": unit, "ge": ge, "le": le, "max_len": max_len, "finite": finite, "doc": doc}
    if isinstance(default, (list, dict, set)):
        raise TypeError("mutable defaults are not allowed in messages; use a tuple")
    return dataclasses.field(default=default, metadata=meta)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Struct:
    """A frozen record that can appear inside a message (no envelope of its own)."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class Message(Struct):
    """Base of every bus message: schema name, version and a timestamp."""

    SCHEMA: ClassVar[str] = ""
    VERSION: ClassVar[int] = 1
    # Narrow links: a number > 0 puts the message on the wire packed (see `_pack_struct`), with this
    # number in the place of SCHEMA (one number per packed schema, registered in shared/messages.py).
    WIRE_ID: ClassVar[int] = 0

    stamp_ns: int = spec(0, unit="ns", ge=0, doc="time the message refers to, on the system clock")


@dataclasses.dataclass(frozen=True)
class _Field:
    name: str
    tp: Any
    required: bool
    unit: str
    ge: float | None
    le: float | None
    max_len: int | None
    finite: bool


_FIELDS: dict[type, tuple[_Field, ...]] = {}


def _fields(cls: type) -> tuple[_Field, ...]:
    cached = _FIELDS.get(cls)
    if cached is not None:
        return cached
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        m = f.metadata
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        out.append(
            _Field(
                f.name,
                hints[f.name],
                required,
                m.get("unit", ""),
                m.get("ge"),
                m.get("le"),
                m.get("max_len"),
                m.get("finite", True),
            )
        )
    _FIELDS[cls] = tuple(out)
    return _FIELDS[cls]


def _check_scalar(path: str, tp: Any, f: _Field, value: Any, err: type[WireError]) -> Any:
    if tp is bool:
        if not isinstance(value, bool):
            raise err("wrong_type", f"{path}: expected bool, got {type(value).__name__}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise err("wrong_type", f"{path}: expected int, got {type(value).__name__}")
        _check_range(path, f, value, err)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise err("wrong_type", f"{path}: expected float, got {type(value).__name__}")
        value = float(value)
        if f.finite and not math.isfinite(value):
            raise err("non_finite", f"{path}: {value!r} is not finite")
        _check_range(path, f, value, err)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise err("wrong_type", f"{path}: expected str, got {type(value).__name__}")
        _check_len(path, f, value, err)
        return value
    if tp is bytes:
        if not isinstance(value, (bytes, bytearray, memoryview)):
            raise err("wrong_type", f"{path}: expected bytes, got {type(value).__name__}")
        value = bytes(value)
        _check_len(path, f, value, err)
        return value
    raise TypeError(f"unsupported field type {tp!r} at {path}")


def _check_range(path: str, f: _Field, value: float, err: type[WireError]) -> None:
    if (f.ge is not None and value < f.ge) or (f.le is not None and value > f.le):
        raise err("out_of_range", f"{path}: {value!r} outside [{f.ge}, {f.le}] {f.unit}".rstrip())


def _check_len(path: str, f: _Field, value: Any, err: type[WireError]) -> None:
    if f.max_len is not None and len(value) > f.max_len:
        raise err("too_long", f"{path}: length {len(value)} > {f.max_len}")


@functools.cache
def _shape(tp: Any) -> tuple[Any, tuple[Any, ...]]:
    """(origin, args) of a field type, computed once per type: this runs for every field of every message."""
    return get_origin(tp), get_args(tp)


def _convert(path: str, tp: Any, f: _Field, value: Any, err: type[WireError], to_wire: bool) -> Any:
    """Validate `value` against `tp`; return it as a wire value (to_wire) or as a Python value."""
    origin, tp_args = _shape(tp)
    if origin is types.UnionType or origin is typing.Union:
        args = [a for a in tp_args if a is not type(None)]
        if value is None:
            if type(None) in tp_args:
                return None
            raise err("wrong_type", f"{path}: None not allowed")
        return _convert(path, args[0], f, value, err, to_wire)
    if origin is Literal:
        allowed = tp_args
        if value not in allowed or type(value) is not type(allowed[0]):
            raise err("bad_enum", f"{path}: {value!r} not one of {allowed}")
        return value
    if origin is tuple:
        targs = tp_args
        if not isinstance(value, (list, tuple)):
            raise err("wrong_type", f"{path}: expected a sequence, got {type(value).__name__}")
        if len(targs) == 2 and targs[1] is Ellipsis:
            _check_len(path, f, value, err)
            elem_types = [targs[0]] * len(value)
        else:
            if len(value) != len(targs):
                raise err("wrong_length", f"{path}: expected {len(targs)} items, got {len(value)}")
            elem_types = list(targs)
        items = [
            _convert(f"{path}[{i}]", t, f, v, err, to_wire)
            for i, (t, v) in enumerate(zip(elem_types, value, strict=True))
        ]
        return items if to_wire else tuple(items)
    if isinstance(tp, type) and issubclass(tp, Struct):
        if to_wire:
            if not isinstance(value, tp):
                raise err("wrong_type", f"{path}: expected {tp.__name__}")
            return _to_wire_map(tp, value, err, path)
        if not isinstance(value, Mapping):
            raise err("wrong_type", f"{path}: expected a map for {tp.__name__}")
        return _from_wire_map(tp, value, path)
    return _check_scalar(path, tp, f, value, err)


def _to_wire_map(cls: type, msg: Any, err: type[WireError], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in _fields(cls):
        out[f.name] = _convert(f"{prefix}{f.name}", f.tp, f, getattr(msg, f.name), err, True)
    return out


def _from_wire_map(cls: type[S], data: Mapping[str, Any], prefix: str = "") -> S:
    known = _fields(cls)
    names = {f.name for f in known}
    for k in data:
        if k in (SCHEMA_KEY, VERSION_KEY) and not prefix:
            continue
        if k not in names:
            raise DecodeError("unknown_field", f"{prefix}{k!s}")
    kwargs: dict[str, Any] = {}
    for f in known:
        if f.name not in data:
            if f.required:
                raise DecodeError("missing_field", f"{prefix}{f.name}")
            continue
        kwargs[f.name] = _convert(f"{prefix}{f.name}", f.tp, f, data[f.name], DecodeError, False)
    return cls(**kwargs)


# -- compiled fast path
# `_convert` above is the reference: it defines every accepted value and every error. The fast path
# below is compiled once per class into closures that accept only the common, plainly valid values
# (exact types, in range) and produce the very same output; anything else raises `_Slow` and that
# field goes through `_convert`, so errors, their reasons and details are the reference ones.


T = TypeVar("T")


def _per_class(build: Callable[[type], T]) -> Callable[[type], T]:
    """Memoise a compiler by class (functools.cache, typed for classes)."""
    built: dict[type, T] = {}

    def get(cls: type) -> T:
        out = built.get(cls)
        if out is None:
            out = built[cls] = build(cls)
        return out

    return get


class _Slow(Exception):
    """The fast path cannot decide this value; the reference path handles it."""


Conv = Callable[[Any], Any]


def _fast_scalar(tp: Any, f: _Field) -> Conv:
    lo = -math.inf if f.ge is None else f.ge
    hi = math.inf if f.le is None else f.le
    max_len = f.max_len
    isfinite = math.isfinite
    if tp is float:
        finite = f.finite

        def conv_float(v: Any) -> Any:
            t = type(v)
            if t is not float:
                if t is not int:
                    raise _Slow
                v = float(v)
            if (finite and not isfinite(v)) or not lo <= v <= hi:
                raise _Slow
            return v

        return conv_float
    if tp is int:

        def conv_int(v: Any) -> Any:
            if type(v) is not int or not lo <= v <= hi:
                raise _Slow
            return v

        return conv_int
    if tp is bool:

        def conv_bool(v: Any) -> Any:
            if type(v) is not bool:
                raise _Slow
            return v

        return conv_bool
    if tp is str or tp is bytes:

        def conv_seq(v: Any) -> Any:
            if type(v) is not tp or (max_len is not None and len(v) > max_len):
                raise _Slow
            return v

        return conv_seq

    def conv_unsupported(v: Any) -> Any:
        raise _Slow

    return conv_unsupported


def _fast(tp: Any, f: _Field, to_wire: bool) -> Conv:
    """A strict converter for `tp`: the reference result, or `_Slow`."""
    origin, tp_args = _shape(tp)
    if origin is types.UnionType or origin is typing.Union:
        inner = _fast([a for a in tp_args if a is not type(None)][0], f, to_wire)
        none_ok = type(None) in tp_args

        def conv_optional(v: Any) -> Any:
            if v is None:
                if none_ok:
                    return None
                raise _Slow
            return inner(v)

        return conv_optional
    if origin is Literal:
        allowed = frozenset(tp_args)
        kind = type(tp_args[0])

        def conv_literal(v: Any) -> Any:
            if type(v) is not kind or v not in allowed:
                raise _Slow
            return v

        return conv_literal
    if origin is tuple:
        max_len = f.max_len
        if len(tp_args) == 2 and tp_args[1] is Ellipsis:
            elem = _fast(tp_args[0], f, to_wire)

            def conv_var(v: Any) -> Any:
                t = type(v)
                if (t is not tuple and t is not list) or (max_len is not None and len(v) > max_len):
                    raise _Slow
                items = [elem(x) for x in v]
                return items if to_wire else tuple(items)

            return conv_var
        elems = tuple(_fast(a, f, to_wire) for a in tp_args)
        n = len(elems)

        def conv_fixed(v: Any) -> Any:
            t = type(v)
            if (t is not tuple and t is not list) or len(v) != n:
                raise _Slow
            items = [c(x) for c, x in zip(elems, v, strict=True)]
            return items if to_wire else tuple(items)

        return conv_fixed
    if isinstance(tp, type) and issubclass(tp, Struct):
        if to_wire:
            return _fast_encoder(tp)
        return _fast_decoder(tp)
    return _fast_scalar(tp, f)


@_per_class
def _fast_encoder(cls: type) -> Conv:
    fields = tuple((f.name, _fast(f.tp, f, True)) for f in _fields(cls))

    def enc(msg: Any) -> dict[str, Any]:
        if not isinstance(msg, cls):
            raise _Slow
        return {name: conv(getattr(msg, name)) for name, conv in fields}

    return enc


@_per_class
def _fast_decoder(cls: type) -> Conv:
    fields = tuple((f.name, f.required, _fast(f.tp, f, False)) for f in _fields(cls))
    names = frozenset(f.name for f in _fields(cls))

    def dec(data: Any) -> Any:
        if type(data) is not dict:
            raise _Slow
        for k in data:
            if k not in names:
                raise _Slow
        kwargs: dict[str, Any] = {}
        for name, required, conv in fields:
            if name in data:
                kwargs[name] = conv(data[name])
            elif required:
                raise _Slow
        return cls(**kwargs)

    return dec


@_per_class
def _top_encoder(cls: type) -> Callable[[Any, type[WireError]], dict[str, Any]]:
    """Message -> wire map, field by field: a field the fast path declines takes the reference path."""
    fields = tuple((f.name, f, _fast(f.tp, f, True)) for f in _fields(cls))

    def enc(msg: Any, err: type[WireError]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for name, f, conv in fields:
            value = getattr(msg, name)
            try:
                out[name] = conv(value)
            except _Slow:
                out[name] = _convert(name, f.tp, f, value, err, True)
        return out

    return enc


@_per_class
def _top_decoder(cls: type) -> Callable[[Mapping[str, Any]], Any]:
    """Wire map (envelope included) -> message, with the reference checks in the reference order."""
    fields = tuple((f.name, f, _fast(f.tp, f, False)) for f in _fields(cls))
    allowed = frozenset(f.name for f in _fields(cls)) | {SCHEMA_KEY, VERSION_KEY}

    def dec(data: Mapping[str, Any]) -> Any:
        for k in data:
            if k not in allowed:
                raise DecodeError("unknown_field", f"{k!s}")
        kwargs: dict[str, Any] = {}
        for name, f, conv in fields:
            if name not in data:
                if f.required:
                    raise DecodeError("missing_field", name)
                continue
            value = data[name]
            try:
                kwargs[name] = conv(value)
            except _Slow:
                kwargs[name] = _convert(name, f.tp, f, value, DecodeError, False)
        return cls(**kwargs)

    return dec


M = TypeVar("M", bound=Message)
S = TypeVar("S", bound=Struct)


def encode(msg: Message) -> bytes:
    """Validate and serialise a message: a msgpack map with the schema envelope."""
    cls = type(msg)
    body = _top_encoder(cls)(msg, EncodeError)
    if cls.WIRE_ID:
        return msgpack.packb([cls.WIRE_ID, cls.VERSION, *_pack_struct(cls, body)], use_bin_type=True)
    body[SCHEMA_KEY] = cls.SCHEMA
    body[VERSION_KEY] = cls.VERSION
    return msgpack.packb(body, use_bin_type=True)


def unpack(data: bytes | bytearray | memoryview) -> Any:
    """msgpack bytes -> Python objects, with every msgpack failure as a DecodeError."""
    if len(data) > MAX_MESSAGE_BYTES:
        raise DecodeError("too_large", f"{len(data)} bytes")
    try:
        return msgpack.unpackb(data, raw=False, strict_map_key=True)
    except (ValueError, msgpack.UnpackException) as e:  # ExtraData, FormatError, StackError, utf-8
        raise DecodeError("not_msgpack", f"{type(e).__name__}: {e}"[:200]) from None


def decode(cls: type[M], data: bytes | bytearray | memoryview) -> M:
    """Bytes -> a validated message of type `cls`, or DecodeError."""
    obj = unpack(data)
    if cls.WIRE_ID:
        return _decode_packed(cls, obj)
    if not isinstance(obj, dict):
        raise DecodeError("not_a_map", f"top level is {type(obj).__name__}")
    schema = obj.get(SCHEMA_KEY)
    if schema != cls.SCHEMA:
        raise DecodeError("wrong_schema", f"expected {cls.SCHEMA!r}, got {schema!r}"[:200])
    version = obj.get(VERSION_KEY)
    if version != cls.VERSION:
        raise DecodeError("wrong_version", f"{cls.SCHEMA} expected v{cls.VERSION}, got {version!r}"[:200])
    return _top_decoder(cls)(obj)


# -- the packed form, for messages that cross a narrow (acoustic) link
# [WIRE_ID, VERSION, field values in declaration order]: a Literal goes as its index among the
# allowed values, a Struct as the array of its fields, and trailing fields equal to their defaults
# are left out. Encoding validates exactly as the map form does (then packs the validated wire
# values); decoding unpacks to the map form and validates it with the same checks and error reasons.


@_per_class
def _wire_defaults(cls: type) -> tuple[Any, ...]:
    """Each field's default in packed form (`_REQUIRED` where it has none), for trimming."""
    out: list[Any] = []
    for f, df in zip(_fields(cls), dataclasses.fields(cls), strict=True):
        if df.default is not dataclasses.MISSING:
            out.append(_pack(f.tp, _convert(f.name, f.tp, f, df.default, EncodeError, True)))
        elif df.default_factory is not dataclasses.MISSING:
            out.append(_pack(f.tp, _convert(f.name, f.tp, f, df.default_factory(), EncodeError, True)))
        else:
            out.append(_REQUIRED)
    return tuple(out)


_REQUIRED = object()


def _pack(tp: Any, v: Any) -> Any:
    """A validated wire value -> its packed form."""
    if v is None:
        return None
    origin, args = _shape(tp)
    if origin is types.UnionType or origin is typing.Union:
        return _pack([a for a in args if a is not type(None)][0], v)
    if origin is Literal:
        return args.index(v)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return [_pack(args[0], x) for x in v]
        return [_pack(a, x) for a, x in zip(args, v, strict=True)]
    if isinstance(tp, type) and issubclass(tp, Struct):
        return _pack_struct(tp, v)
    return v


def _pack_struct(cls: type, body: Mapping[str, Any]) -> list[Any]:
    out = [_pack(f.tp, body[f.name]) for f in _fields(cls)]
    defaults = _wire_defaults(cls)
    while out and defaults[len(out) - 1] is not _REQUIRED and out[-1] == defaults[len(out) - 1]:
        out.pop()
    return out


def _unpack(tp: Any, v: Any, path: str) -> Any:
    """A packed value -> its wire (map) form; what cannot be told apart is left for the validator."""
    if v is None:
        return None
    origin, args = _shape(tp)
    if origin is types.UnionType or origin is typing.Union:
        return _unpack([a for a in args if a is not type(None)][0], v, path)
    if origin is Literal:
        if type(v) is not int or not 0 <= v < len(args):
            raise DecodeError("bad_enum", f"{path}: {v!r} is not an index of {args}"[:200])
        return args[v]
    if origin is tuple and isinstance(v, list):
        if len(args) == 2 and args[1] is Ellipsis:
            return [_unpack(args[0], x, f"{path}[{i}]") for i, x in enumerate(v)]
        if len(v) == len(args):
            return [_unpack(a, x, f"{path}[{i}]") for i, (a, x) in enumerate(zip(args, v, strict=True))]
        return v
    if isinstance(tp, type) and issubclass(tp, Struct):
        return _unpack_struct(tp, v, path + ".")
    return v


def _unpack_struct(cls: type, items: Any, prefix: str) -> dict[str, Any]:
    fields = _fields(cls)
    if not isinstance(items, list):
        raise DecodeError(
            "wrong_type", f"{prefix.rstrip('.') or cls.__name__}: expected an array for {cls.__name__}"
        )
    if len(items) > len(fields):
        raise DecodeError(
            "unknown_field", f"{prefix}[{len(fields)}]: {cls.__name__} has {len(fields)} fields"
        )
    return {f.name: _unpack(f.tp, v, f"{prefix}{f.name}") for f, v in zip(fields, items, strict=False)}


def _decode_packed(cls: type[M], obj: Any) -> M:
    if not isinstance(obj, list):
        raise DecodeError("not_packed", f"{cls.SCHEMA} is packed, got a {type(obj).__name__}")
    if len(obj) < 2 or type(obj[0]) is not int or obj[0] != cls.WIRE_ID:
        raise DecodeError("wrong_schema", f"expected {cls.SCHEMA} (#{cls.WIRE_ID}), got {obj[:1]!r}"[:200])
    if obj[1] != cls.VERSION or type(obj[1]) is not int:
        raise DecodeError("wrong_version", f"{cls.SCHEMA} expected v{cls.VERSION}, got {obj[1]!r}"[:200])
    return _top_decoder(cls)(_unpack_struct(cls, obj[2:], ""))


def from_plain(cls: type[S], data: Mapping[str, Any]) -> S:
    """A Struct from plain JSON-like types (the shape `to_jsonable` gives), validated as `decode` does."""
    if not isinstance(data, Mapping):
        raise DecodeError("not_a_map", f"expected a map for {cls.__name__}, got {type(data).__name__}")
    return _from_wire_map(cls, data)


def to_jsonable(msg: Struct) -> dict[str, Any]:
    """A message as plain JSON types (bytes as their length), for logs and recordings."""
    out: dict[str, Any] = {}
    for f in _fields(type(msg)):
        out[f.name] = _jsonable(getattr(msg, f.name))
    return out


def _jsonable(v: Any) -> Any:
    if isinstance(v, Struct):
        return to_jsonable(v)
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (bytes, bytearray)):
        return {"bytes": len(v)}
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def json_schema(cls: type[Struct]) -> dict[str, Any]:
    """A JSON Schema of `to_jsonable(cls(...))`, for MCAP channels and documentation."""
    props = {f.name: _json_type(f.tp) for f in _fields(cls)}
    for f in _fields(cls):
        if f.unit:
            props[f.name]["description"] = f.unit
    return {"type": "object", "title": getattr(cls, "SCHEMA", "") or cls.__name__, "properties": props}


def _json_type(tp: Any) -> dict[str, Any]:
    origin = get_origin(tp)
    if origin is types.UnionType or origin is typing.Union:
        args = [a for a in get_args(tp) if a is not type(None)]
        inner = _json_type(args[0])
        return {"anyOf": [inner, {"type": "null"}]}
    if origin is Literal:
        return {"type": "string", "enum": list(get_args(tp))}
    if origin is tuple:
        elems = get_args(tp)
        return {"type": "array", "items": _json_type(elems[0])}
    if isinstance(tp, type) and issubclass(tp, Struct):
        return json_schema(tp)
    simple = {bool: "boolean", int: "integer", float: "number", str: "string"}
    if tp in simple:
        return {"type": simple[tp]}
    if tp is bytes:
        return {"type": "object", "properties": {"bytes": {"type": "integer"}}}
    raise TypeError(f"unsupported field type {tp!r}")
