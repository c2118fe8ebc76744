"""Precompiled JSON encoders for the bus's dataclasses: the recorder's hot path, without pydantic.

A pydantic serializer per message type, with a rounding lambda per float, cost 3-5 µs per message
on the control loop, at about 700 messages a second. For a dataclass whose fields are all plain (float, optional float,
int, bool, str and str enums, bytes, optional int, tuples of str or float) this module writes one
Python function per type: attribute reads, one sum to see that every float is finite, and one
``%`` format into the object's JSON (floats as ``%.Nf``), no intermediate dict, no call per float.
Its output is the pydantic codec's, value for value: the same keys in the same order, floats
rounded to the same decimals (``codec.PRECISION``; ``0.500`` where pydantic writes ``0.5``); a
message with a NaN or an infinity goes to pydantic, which writes ``null``; bytes as standard
base64, which is what the schema declares (``contentEncoding: base64``, how Foxglove decodes
it), where pydantic writes the URL-safe alphabet (``-`` and ``_``; ``codec.load`` takes either).
A type with any other field (a dict, a nested model) gets None here and keeps the pydantic
serializer. A value the compiled encoder cannot take (an int field given a string...) raises,
and the caller falls back to pydantic.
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


def _field(var: str, hint: Any, ndigits: int | None) -> tuple[str, str, bool] | None:
    """(format spec, argument expression, a float the finiteness check covers) for one field; None: not plain.

    Floats go through the one ``%`` format as ``%.Nf`` (correctly rounded, as ``round`` is; the
    value is the same, trailing zeros aside) or ``%r``: no ``round``/``repr`` call per field.
    """
    if hint is float:
        return ("%r" if ndigits is None else f"%.{ndigits}f"), var, True
    if hint is bool:
        return "%s", f'("true" if {var} else "false")', False
    if hint is int:
        return "%d", f"_index({var})", False  # an int, or TypeError (a float here goes to pydantic)
    if hint is str or (isinstance(hint, type) and issubclass(hint, str) and issubclass(hint, Enum)):
        return "%s", f"_STR({var})", False
    if hint is bytes:
        return "%s", f"_b64({var})", False
    inner = _optional(hint)
    if inner is float:
        num = f"repr(float({var}))" if ndigits is None else f'"%.{ndigits}f" % {var}'
        return "%s", f'("null" if {var} is None or {var} - {var} != 0 else {num})', False
    if inner is not None:
        sub = _field(var, inner, ndigits)
        if sub is None or sub[2]:
            return None
        return "%s", f'("null" if {var} is None else "{sub[0]}" % ({sub[1]},))', False
    if typing.get_origin(hint) is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            if args[0] is str:
                return "%s", f"_strs({var})", False
            if args[0] is float:
                return "%s", f"_floats({var})", False
    return None


class NonFinite(ValueError):
    """A NaN or infinite float: the compiled format would write ``nan``; pydantic writes ``null``."""


def compile_dump(cls: type, kept: dict[str, int]) -> Callable[[Any], bytes] | None:
    """The encoder of dataclass ``cls`` (floats rounded per ``kept``: field -> decimals), or None."""
    hints = typing.get_type_hints(cls)
    parts: list[str] = []
    args: list[str] = []
    floats: list[str] = []
    reads: list[str] = []
    for i, f in enumerate(dataclasses.fields(cls)):
        var = f"a{i}"
        spec = _field(var, hints[f.name], kept.get(f.name))
        if spec is None:
            return None
        reads.append(f"    {var} = m.{f.name}")
        parts.append(json.dumps(f.name).replace("%", "%%") + ":" + spec[0])
        args.append(spec[1])
        if spec[2]:
            floats.append(var)
    template = "{" + ",".join(parts) + "}"
    check = ""
    if floats:  # one sum: NaN or infinite if any term is (inf - inf is NaN too)
        total = " + ".join(floats)
        check = f"\n    s = {total}\n    if s - s != 0:\n        raise _NonFinite()"
    body = f"return ({template!r} % ({', '.join(args)},)).encode()" if args else f"return {template!r}.encode()"
    src = "def dump(m):\n" + "\n".join(reads) + check + "\n    " + body + "\n"
    scope: dict[str, Any] = {"_index": operator.index, "_STR": _STR, "_b64": _b64, "_floats": _floats,
                             "_strs": _strs, "_NonFinite": NonFinite}
    exec(compile(src, f"<fastjson {cls.__qualname__}>", "exec"), scope)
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
