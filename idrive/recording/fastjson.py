"""Precompiled JSON encoders for the bus's dataclasses: the recorder's hot path, without pydantic.

A pydantic serializer per message type, with a rounding lambda per float, cost 3-5 µs per message
on the control loop (issue 15). For a dataclass whose fields are all plain (float, optional float,
int, bool, str and str enums, bytes, optional int, tuples of str or float) this module writes one
Python function per type: attribute reads, ``round`` and ``repr`` for floats, one ``%`` format
into the object's JSON, no intermediate dict. Its output is the pydantic codec's, value for value:
the same keys in the same order, floats rounded to the same decimals (``codec.PRECISION``), NaN
and infinities as ``null``; bytes as standard base64, which is what the schema declares
(``contentEncoding: base64``, how Foxglove decodes it), where pydantic writes the URL-safe alphabet
(``-`` and ``_``; both load back, ``codec.load`` takes either). A type with any other field (a dict, a
nested model) gets None here and keeps the pydantic serializer. A value the compiled encoder
cannot take (an int field given a string...) raises, and the caller falls back to pydantic.
"""

from __future__ import annotations

import binascii
import dataclasses
import json.encoder
import operator
import types
import typing
from collections.abc import Callable
from enum import Enum
from typing import Any

_STR = json.encoder.encode_basestring  # C-accelerated, keeps non-ASCII as UTF-8 like pydantic does


def _b64(v: bytes) -> str:
    return '"' + binascii.b2a_base64(v, newline=False).decode("ascii") + '"'


def _floats(v: Any) -> str:
    return "[" + ",".join(repr(float(x)) if x - x == 0 else "null" for x in v) + "]"


def _strs(v: Any) -> str:
    return "[" + ",".join(_STR(x) for x in v) + "]"


def _optional(hint: Any) -> Any | None:
    """``X | None`` -> X; anything else -> None."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(hint)) == 2:
            return args[0]
    return None


def _expr(var: str, hint: Any, ndigits: int | None) -> str | None:
    """A Python expression giving the JSON text of ``var`` of type ``hint``; None: not a plain field."""
    if hint is float:
        num = f"repr(round({var}, {ndigits}))" if ndigits is not None else f"repr(float({var}))"
        return f'({num} if {var} - {var} == 0 else "null")'
    if hint is bool:
        return f'("true" if {var} else "false")'
    if hint is int:
        return f"str(_index({var}))"  # an int, or TypeError (a float here goes to pydantic)
    if hint is str or (isinstance(hint, type) and issubclass(hint, str) and issubclass(hint, Enum)):
        return f"_STR({var})"
    if hint is bytes:
        return f"_b64({var})"
    inner = _optional(hint)
    if inner is not None:
        sub = _expr(var, inner, ndigits)
        return None if sub is None else f'("null" if {var} is None else {sub})'
    if typing.get_origin(hint) is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            if args[0] is str:
                return f"_strs({var})"
            if args[0] is float:
                return f"_floats({var})"
    return None


def compile_dump(cls: type, kept: dict[str, int]) -> Callable[[Any], bytes] | None:
    """The encoder of dataclass ``cls`` (floats rounded per ``kept``: field -> decimals), or None."""
    hints = typing.get_type_hints(cls)
    parts: list[str] = []
    exprs: list[str] = []
    reads: list[str] = []
    for i, f in enumerate(dataclasses.fields(cls)):
        var = f"a{i}"
        e = _expr(var, hints[f.name], kept.get(f.name))
        if e is None:
            return None
        reads.append(f"    {var} = m.{f.name}")
        parts.append(json.dumps(f.name).replace("%", "%%") + ":%s")
        exprs.append(e)
    template = "{" + ",".join(parts) + "}"
    src = "def dump(m):\n" + "\n".join(reads) + (
        f"\n    return ({template!r} % ({', '.join(exprs)},)).encode()\n" if exprs else f"\n    return {template!r}.encode()\n")
    scope: dict[str, Any] = {"_index": operator.index, "_STR": _STR, "_b64": _b64, "_floats": _floats, "_strs": _strs}
    exec(compile(src, f"<fastjson {cls.__qualname__}>", "exec"), scope)  # noqa: S102 — our own generated source
    fn: Callable[[Any], bytes] = scope["dump"]
    return fn


def with_fallback(fast: Callable[[Any], bytes], slow: Callable[[Any], bytes]) -> Callable[[Any], bytes]:
    """``fast``, and ``slow`` for the odd value ``fast`` cannot take."""
    def dump(m: Any) -> bytes:
        try:
            return fast(m)
        except Exception:
            return slow(m)

    dump.reference = slow  # type: ignore[attr-defined]  # the pydantic serializer, for the tests' comparison
    dump.fast = fast  # type: ignore[attr-defined]
    return dump
