"""The catalogue's JSON encoding (messages.encode_json), faster: each record class gets a converter
generated once from its type hints (fields read directly, floats NaN-checked, bytes base64,
nested records and lists converted by their own converters), then the C JSON encoder runs once.
messages.to_dict walks every value through is_dataclass/isinstance chains, which was a third of the
logger's Python time. Output is byte-identical to messages.encode_json (tested over every record
type); a type it does not know falls back to messages.to_dict."""

from __future__ import annotations

import base64
import dataclasses
import json
import types
import typing
from collections.abc import Callable
from typing import Any

from aerodisp import messages

_encode = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode
_PLAIN = (int, str, bool, type(None))
_CONVERTERS: dict[type, Callable[[Any], Any]] = {}


def _flt(x: Any) -> Any:
    return None if x != x else x  # NaN never reaches a record: None (None != None is False: kept)


def _b64(x: Any) -> Any:
    return None if x is None else base64.b64encode(bytes(x)).decode("ascii")


def _seq(x: Any) -> Any:
    return None if x is None else [_conv(e) for e in x]


def _conv(v: Any) -> Any:
    t = type(v)
    if t in _PLAIN:
        return v
    if t is float:
        return None if v != v else v
    conv = _CONVERTERS.get(t)
    if conv is None:
        if t is list or t is tuple:
            return [_conv(x) for x in v]
        if not dataclasses.is_dataclass(t):
            return messages.to_dict(v)
        conv = _CONVERTERS[t] = _compile(t)
    return conv(v)


def _helper_for(tp: Any) -> str | None:
    """Name of the helper that converts a field of type tp; None when it is stored as it is."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return _helper_for(args[0]) if len(args) == 1 else "_conv"
    if tp in (int, str, bool):
        return None
    if tp is float:
        return "_flt"
    if tp is bytes:
        return "_b64"
    if origin in (list, tuple):
        return "_seq"
    return "_conv"


def _compile(cls: type) -> Callable[[Any], Any]:
    hints = typing.get_type_hints(cls)
    items = []
    for f in dataclasses.fields(cls):
        helper = _helper_for(hints[f.name])
        items.append(f"{f.name!r}: {helper}(v.{f.name})" if helper else f"{f.name!r}: v.{f.name}")
    src = "def conv(v):\n    return {" + ", ".join(items) + "}\n"
    scope = {"_flt": _flt, "_b64": _b64, "_seq": _seq, "_conv": _conv}
    exec(compile(src, f"<fastjson {cls.__name__}>", "exec"), scope)  # once per record class
    return scope["conv"]


def encode_json(obj: Any) -> bytes:
    try:
        return _encode(_conv(obj)).encode()
    except ValueError:  # e.g. a NaN in a field typed int: the generic path cleans what the fast one trusts
        return messages.encode_json(obj)
