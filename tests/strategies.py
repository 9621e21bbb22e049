"""Hypothesis strategies for every message type, derived from the message definitions.

`valid(cls)` draws messages that satisfy every field's type, range and length; `wire_garbage(cls)`
draws byte strings that must be rejected (random bytes, truncations, wrong types, non-finite and
out-of-range values) or, where they happen to be valid, decode to a valid message.
"""

from __future__ import annotations

import math
import types
import typing
from typing import Any, Literal, get_args, get_origin

import msgpack
from hypothesis import strategies as st

from shared.wire import SCHEMA_KEY, VERSION_KEY, Message, Struct, _Field, _fields, encode

TEXT_CAP = 40  # long strings are tested separately; keep examples small
SEQ_CAP = 4


def _scalar(tp: Any, f: _Field) -> st.SearchStrategy[Any]:
    if tp is bool:
        return st.booleans()
    if tp is int:
        lo = int(f.ge) if f.ge is not None else -(2**40)
        hi = int(f.le) if f.le is not None else 2**40
        return st.integers(lo, min(hi, lo + 2**40))
    if tp is float:
        lo = f.ge if f.ge is not None else -1e12
        hi = f.le if f.le is not None else 1e12
        return st.floats(lo, hi, allow_nan=False, allow_infinity=False)
    if tp is str:
        return st.text(max_size=min(f.max_len or TEXT_CAP, TEXT_CAP))
    if tp is bytes:
        return st.binary(max_size=min(f.max_len or 64, 64))
    raise TypeError(tp)


def _value(tp: Any, f: _Field) -> st.SearchStrategy[Any]:
    origin = get_origin(tp)
    if origin is types.UnionType or origin is typing.Union:
        return st.one_of(*[st.none() if a is type(None) else _value(a, f) for a in get_args(tp)])
    if origin is Literal:
        return st.sampled_from(get_args(tp))
    if origin is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return st.lists(_value(args[0], f), max_size=min(f.max_len or SEQ_CAP, SEQ_CAP)).map(tuple)
        return st.tuples(*[_value(a, f) for a in args])
    if isinstance(tp, type) and issubclass(tp, Struct):
        return valid(tp)
    return _scalar(tp, f)


def valid(cls: type[Struct]) -> st.SearchStrategy[Any]:
    return st.builds(cls, **{f.name: _value(f.tp, f) for f in _fields(cls)})


_bad_scalars = st.one_of(
    st.just(math.nan),
    st.just(math.inf),
    st.just(-math.inf),
    st.just(1e300),
    st.just(-1e300),
    st.integers(-(2**63), 2**63 - 1),
    st.text(max_size=8),
    st.binary(max_size=8),
    st.none(),
    st.booleans(),
    st.lists(st.integers(-1000, 1000), max_size=3),
    st.dictionaries(st.text(max_size=3), st.integers(-9, 9), max_size=2),
)


@st.composite
def corrupted(draw: st.DrawFn, cls: type[Message]) -> bytes:
    """A valid message's wire map with one field replaced by a value of the wrong kind."""
    msg = draw(valid(cls))
    body = msgpack.unpackb(encode(msg), raw=False)
    if cls.WIRE_ID:  # packed: [id, version, fields...]; replace or add one field
        i = draw(st.integers(2, len(_fields(cls)) + 1))
        body += [None] * (i + 1 - len(body))
        body[i] = draw(_bad_scalars)
        return msgpack.packb(body, use_bin_type=True)
    names = [f.name for f in _fields(cls)]
    body[draw(st.sampled_from(names))] = draw(_bad_scalars)
    return msgpack.packb(body, use_bin_type=True)


@st.composite
def truncated(draw: st.DrawFn, cls: type[Message]) -> bytes:
    data = encode(draw(valid(cls)))
    return data[: draw(st.integers(0, max(0, len(data) - 1)))]


@st.composite
def envelope_wrong(draw: st.DrawFn, cls: type[Message]) -> bytes:
    body = msgpack.unpackb(encode(draw(valid(cls))), raw=False)
    which = draw(st.sampled_from(["schema", "version", "drop_schema", "extra_field"]))
    if cls.WIRE_ID:
        if which == "schema":
            body[0] = draw(st.integers(-(2**31), 2**31).filter(lambda v: v != cls.WIRE_ID))
        elif which == "version":
            body[1] = draw(st.integers(-(2**31), 2**31).filter(lambda v: v != cls.VERSION))
        elif which == "drop_schema":
            body = body[1:]
        else:
            body += [None] * (len(_fields(cls)) + 2 - len(body)) + [1]
        return msgpack.packb(body, use_bin_type=True)
    if which == "schema":
        body[SCHEMA_KEY] = draw(st.text(max_size=10).filter(lambda s: s != cls.SCHEMA))
    elif which == "version":
        body[VERSION_KEY] = draw(st.integers(-(2**31), 2**31).filter(lambda v: v != cls.VERSION))
    elif which == "drop_schema":
        body.pop(SCHEMA_KEY)
    else:
        body["zz_unknown"] = 1
    return msgpack.packb(body, use_bin_type=True)


def wire_garbage(cls: type[Message]) -> st.SearchStrategy[bytes]:
    return st.one_of(st.binary(max_size=256), truncated(cls), corrupted(cls), envelope_wrong(cls))
