"""The catalogue's JSON encoding (messages.encode_json), faster: each record class gets a converter
generated once from its type hints (fields read directly, floats NaN-checked, bytes base64,
nested records and lists converted by their own converters), then the C JSON encoder runs once.
messages.to_dict walks every value through is_dataclass/isinstance chains, which was a third of the
logger's Python time. Output is byte-identical to messages.encode_json (tested over every record
type); a type it does not know falls back to messages.to_dict. First tried: a generated function per class that writes
the JSON text directly (see below); the dict path runs only when it meets a type it does not accept."""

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
_str = json.encoder.encode_basestring_ascii  # what the encoder above writes strings with (ensure_ascii)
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


# ---- direct text: each record class also gets a generated function writing its JSON text itself ------
# (no dict per record, no C encoder pass over it: 1/3 less CPU for a Measurement; float repr is the rest).
# It accepts only exact types (float, int, str, bool, None, bytes, lists/tuples, records it knows) and
# raises _Unsure for anything else, so that the dict path above decides; NaN -> null, like _flt.


class _Unsure(Exception):
    pass


_frepr, _irepr = float.__repr__, int.__repr__
_TEXT: dict[type, Callable[[Any], str]] = {}


def _tf(x: Any) -> str:
    t = type(x)
    if t is float:
        if x - x == 0.0:  # finite
            return _frepr(x)
        if x != x:
            return "null"
        raise _Unsure  # +-inf: the dict path raises what the catalogue encoder raises
    if x is None:
        return "null"
    if t is int:
        return _irepr(x)
    raise _Unsure


def _ti(x: Any) -> str:
    if type(x) is int:
        return _irepr(x)
    if x is None:
        return "null"
    raise _Unsure


def _ts(x: Any) -> str:
    if type(x) is str:
        return _str(x)
    if x is None:
        return "null"
    raise _Unsure


def _tb(x: Any) -> str:
    if x is True:
        return "true"
    if x is False:
        return "false"
    if x is None:
        return "null"
    raise _Unsure


def _tbytes(x: Any) -> str:
    if type(x) in (bytes, bytearray, memoryview):
        return '"' + base64.b64encode(bytes(x)).decode("ascii") + '"'
    if x is None:
        return "null"
    raise _Unsure


def _tany(x: Any) -> str:
    t = type(x)
    if t is float:
        return _tf(x)
    if t is int:
        return _irepr(x)
    if t is str:
        return _str(x)
    if x is None:
        return "null"
    if t is bool:
        return _tb(x)
    if t is list or t is tuple:
        return "[" + ",".join([_tany(e) for e in x]) + "]"
    text = _TEXT.get(t)
    if text is None:
        if not dataclasses.is_dataclass(t):
            raise _Unsure
        text = _TEXT[t] = _compile_text(t)
    return text(x)


def _tseq(x: Any) -> str:
    if x is None:
        return "null"
    if type(x) is list or type(x) is tuple:
        return "[" + ",".join([_tany(e) for e in x]) + "]"
    raise _Unsure


def _tfseq(x: Any) -> str:
    """A list/tuple of floats (positions, quaternions): one %-format for all of it."""
    t = type(x)
    if t is tuple or t is list:
        tpl = _SEQ_TPL.get(len(x))
        if tpl is None:
            tpl = _SEQ_TPL[len(x)] = "[" + ",".join(["%s"] * len(x)) + "]"
        return tpl % tuple([e if type(e) is float and e - e == 0.0 else _tf(e) for e in x])
    if x is None:
        return "null"
    raise _Unsure


_SEQ_TPL: dict[int, str] = {}


def _union_arg(tp: Any) -> Any:
    """T of `T | None`; tp itself when it is no such union; None for a wider union."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return args[0] if len(args) == 1 else None
    return tp


def _field_expr(tp: Any, attr: str, scope: dict[str, Any], building: set[type]) -> str:
    """A Python expression giving the JSON text of v.<attr> (or a value whose str() is that text: float
    and int repr are done by the one %-format of the record), with the common exact type tested inline
    and anything else handed to the checking helpers, which null None/NaN or raise _Unsure as before."""
    x = f"(x := v.{attr})"
    tp = _union_arg(tp)
    if tp is float:
        return f"(x if type({x}) is float and x - x == 0.0 else _tf(x))"
    if tp is int:
        return f"(x if type({x}) is int else _ti(x))"
    if tp is str:
        return f"(_str(x) if type({x}) is str else _ts(x))"
    if tp is bool:
        return f'("true" if {x} is True else "false" if x is False else _tb(x))'
    if tp is bytes:
        return f"_tbytes(v.{attr})"
    origin = typing.get_origin(tp)
    if origin in (list, tuple):
        args = [a for a in typing.get_args(tp) if a is not Ellipsis]
        if args and all(a is float for a in args):
            return f"_tfseq(v.{attr})"
        if len(set(args)) == 1 and dataclasses.is_dataclass(args[0]) and args[0] not in building:
            name = _record_text(args[0], scope, building)
            return (f'("[" + ",".join([{name}(e) if type(e) is {name}_cls else _tany(e) for e in x]) + "]" '
                    f"if type({x}) is list or type(x) is tuple else _tseq(x))")
        return f"_tseq(v.{attr})"
    if isinstance(tp, type) and dataclasses.is_dataclass(tp) and tp not in building:
        name = _record_text(tp, scope, building)
        return f"({name}(x) if type({x}) is {name}_cls else _tany(x))"
    return f"_tany(v.{attr})"


def _record_text(cls: type, scope: dict[str, Any], building: set[type]) -> str:
    """Name in scope of the text function of a nested record class (compiled once, shared)."""
    name = f"_text_{cls.__name__}"
    if name not in scope:
        scope[name] = _TEXT.get(cls) or _compile_text(cls, building)
        scope[name + "_cls"] = cls
    return name


def _compile_text(cls: type, building: set[type] | None = None) -> Callable[[Any], str]:
    """One function per record class: every field's text computed inline and put into a template of
    the record's keys by one %-format (no concatenation chain, no call per float)."""
    building = (building or set()) | {cls}
    hints = typing.get_type_hints(cls)
    scope: dict[str, Any] = {"_ti": _ti, "_ts": _ts, "_tb": _tb, "_tf": _tf, "_tbytes": _tbytes, "_tany": _tany,
                             "_tseq": _tseq, "_tfseq": _tfseq, "_str": _str}
    keys, exprs = [], []
    for i, f in enumerate(dataclasses.fields(cls)):
        keys.append((("{" if i == 0 else ",") + _str(f.name) + ":").replace("%", "%%") + "%s")
        exprs.append(_field_expr(hints[f.name], f.name, scope, building))
    if not keys:
        src = 'def text(v):\n    return "{}"\n'
    else:
        scope["_tpl"] = "".join(keys) + "}"
        src = "def text(v):\n    return _tpl % (\n" + "".join(f"        {e},\n" for e in exprs) + "    )\n"
    exec(compile(src, f"<fastjson text {cls.__name__}>", "exec"), scope)  # once per record class
    _TEXT[cls] = scope["text"]
    return scope["text"]


def encode_json(obj: Any) -> bytes:
    try:
        return _tany(obj).encode()
    except _Unsure:
        pass
    try:
        return _encode(_conv(obj)).encode()
    except ValueError:  # e.g. a NaN in a field typed int: the generic path cleans what the fast one trusts
        return messages.encode_json(obj)
