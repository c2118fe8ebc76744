"""The names and origins a web surface (operator page, live view) answers to, as config values.

A browser tells a server which name it used (``Host``) and which page is talking (``Origin``); the
daemon admits a request only when both are ones it serves (``idrive.daemon.admission``). That check is
an exact comparison, so the configured values are normalised here, once, to the form a browser sends:
lower case, IPv6 in brackets, an IPv4 address in dotted decimal, no port (the port is the server's own),
no trailing dot. Anything that is not one plain name — a wildcard, a scheme, a port, a path, user info —
is refused with the reason, because a rule the operator cannot read exactly is no rule.
"""

from __future__ import annotations

import ipaddress
import re
from typing import Annotated

from pydantic import AfterValidator

_LABEL = re.compile(r"^(?!-)[a-z0-9_-]{1,63}(?<!-)$")
_SCHEME = re.compile(r"^[a-z][a-z0-9+.-]*$")
DEFAULT_PORTS = {"http": 80, "https": 443}
WILDCARD_HOSTS = ("0.0.0.0", "::", "")  # listen on every interface: no name to serve by itself


def host_name(v: str) -> str:
    """A bare host name or address, normalised as a browser sends it in ``Host`` (no port)."""
    if not v:
        raise ValueError("empty: give a host name or address, e.g. robot.farm or 192.168.1.20")
    if v != v.strip() or any(c.isspace() for c in v):
        raise ValueError("contains white space")
    if "*" in v:
        raise ValueError("no wildcards; list each name the robot is opened by")
    if "://" in v:
        raise ValueError("a host name, without a scheme (robot.farm, not http://robot.farm)")
    if any(c in v for c in "@/?#\\"):
        raise ValueError("a bare host name, without user info, path or query")
    if not v.isascii():
        raise ValueError("write an international name in its ASCII form (xn--...), "
                         "as the browser sends it")
    inner = v[1:-1] if v.startswith("[") and v.endswith("]") else v
    try:
        addr = ipaddress.ip_address(inner)
    except ValueError:
        addr = None
    if addr is not None:
        if addr.version == 6:
            if getattr(addr, "scope_id", None):
                raise ValueError("a link-local address with a zone is not a name a browser can use")
            return f"[{addr.compressed}]"
        return str(addr)
    if ":" in v or "[" in v or "]" in v:
        raise ValueError("no port (the server's own port is used) and no brackets around a name")
    name = v.lower()
    if name.endswith("."):
        raise ValueError("no trailing dot (the name is matched exactly, as the browser sends it)")
    if len(name) > 253:
        raise ValueError("longer than 253 characters: not a host name")
    labels = name.split(".")
    if not all(_LABEL.match(label) for label in labels):
        raise ValueError("not a host name (letters, digits and hyphens, in dot-separated labels)")
    if labels[-1].isdigit():
        raise ValueError("not a valid IPv4 address (a name's last label is never all digits)")
    return name


def web_origin(v: str) -> str:
    """A browser origin (``scheme://host[:port]``), normalised as a browser serialises it."""
    if v == "null":
        raise ValueError("'null' is refused: any web page can send it, from a sandboxed frame")
    if "*" in v:
        raise ValueError("no wildcards; list each origin")
    scheme, sep, rest = v.partition("://")
    scheme = scheme.lower()
    if not sep or not _SCHEME.match(scheme):
        raise ValueError("not an origin: scheme://host[:port], e.g. https://app.foxglove.dev")
    if rest.endswith("/"):  # copied from the address bar: the origin has no path
        rest = rest[:-1]
    if any(c in rest for c in "/?#@"):
        raise ValueError("an origin is scheme://host[:port], without user info, path or query")
    if not rest:
        if scheme in DEFAULT_PORTS:
            raise ValueError(f"an {scheme} origin needs a host")
        return f"{scheme}://"
    host, port = rest, None
    if rest.startswith("["):
        close = rest.find("]")
        if close < 0:
            raise ValueError("an IPv6 address needs its closing bracket")
        host, tail = rest[:close + 1], rest[close + 1:]
        if tail:
            if not tail.startswith(":"):
                raise ValueError("not an origin: scheme://host[:port]")
            port = tail[1:]
    elif ":" in rest:
        host, port = rest.rsplit(":", 1)
    name = host_name(host)
    if port is not None:
        if not port.isdigit() or not 1 <= int(port) <= 65535:
            raise ValueError("the port must be a number from 1 to 65535")
        if int(port) != DEFAULT_PORTS.get(scheme):
            return f"{scheme}://{name}:{int(port)}"
    return f"{scheme}://{name}"


HostName = Annotated[str, AfterValidator(host_name)]
WebOrigin = Annotated[str, AfterValidator(web_origin)]


def listen_names(host: str) -> tuple[str, ...]:
    """The listen address as a served name, unless it is every interface (then it names nothing)."""
    if host in WILDCARD_HOSTS:
        return ()
    try:
        return (host_name(host),)
    except ValueError:
        return ()
