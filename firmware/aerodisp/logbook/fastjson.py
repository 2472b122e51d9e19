"""The catalogue's JSON encoding (messages.encode_json), faster: dispatch on the exact type
instead of is_dataclass/isinstance chains, field names cached per class, the C JSON encoder
called once. Output is byte-identical to messages.encode_json (tested over every record type);
anything unexpected falls back to messages.to_dict."""

from __future__ import annotations

import base64
import dataclasses
import json
from typing import Any

from aerodisp import messages

_encode = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode
_PLAIN = (int, str, bool, type(None))
_FIELDS: dict[type, tuple[str, ...]] = {}


def _fields(t: type) -> tuple[str, ...] | None:
    names = _FIELDS.get(t)
    if names is None and dataclasses.is_dataclass(t):
        names = _FIELDS[t] = tuple(f.name for f in dataclasses.fields(t))
    return names


def _conv(v: Any) -> Any:
    t = type(v)
    if t in _PLAIN:
        return v
    if t is float:
        return None if v != v else v
    if t is list or t is tuple:
        return [_conv(x) for x in v]
    if t is bytes or t is bytearray or t is memoryview:
        return base64.b64encode(bytes(v)).decode("ascii")
    names = _fields(t)
    if names is not None:
        return {n: _conv(getattr(v, n)) for n in names}
    return messages.to_dict(v)


def encode_json(obj: Any) -> bytes:
    return _encode(_conv(obj)).encode()
