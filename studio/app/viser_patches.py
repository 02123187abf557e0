"""Every patch of viser, in one module: who may talk to the studio's server.

viser 1.1.1 checks neither the websocket's `Origin` nor the `Host` header and has no authentication, so any page the
user visits (another localhost port, any web site, a DNS-rebound name) could open `ws://127.0.0.1:PORT`, read the
GUI state and press every button. viser starts its server with `websockets.asyncio.server.serve(...)` inside
`WebsockServer._background_worker` (viser/infra/_infra.py), in a loop over ports that moves on when one is taken.
We give that one module a `websockets` whose `serve` wraps viser's `process_request` hook with `Guard.check`, which
runs before viser serves a file and before any websocket handshake:

- the `Host` header must name an allowed host at the port actually bound (read from the connection's socket, so
  the port loop and port 0 are both right): DNS rebinding sends the attacker's name, and is refused;
- a websocket upgrade's `Origin` must be the page's own (`Origin` == `Host`); browsers always send it, so a page
  from any other origin is refused before it gets a byte of GUI state. A client without `Origin` is not a browser
  (it could send any header it likes), so the Host check and the secret are what hold it off;
- with a secret (required beyond 127.0.0.1): `?secret=` on the page's URL sets a `SameSite=Strict`, `HttpOnly`
  cookie (viser's client drops the query string when it builds the websocket URL, so the cookie carries it), and
  every other request must bring the cookie or the query.

Nothing outside this module touches viser's internals; `tests/test_viser_patches.py` pins viser 1.1.1 and the
hash of the patched function, so an upgrade fails loudly instead of leaving the server open.
"""

from __future__ import annotations

import hashlib
import hmac
import http
import inspect
import ipaddress
import secrets
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import parse_qsl, urlencode, urlsplit

import viser
import viser.infra._infra as _infra
import websockets
import websockets.asyncio.server
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

#: The viser release these patches were written against, and the sha256 of the function they reach into
#: (`inspect.getsource(WebsockServer._background_worker)`). Both are checked by `install()` and by a test.
VISER_VERSION = "1.1.1"
PATCHED_SOURCE_SHA256 = "59b19aac01fb31a3152895fce817813bf5592078b6004d510f843f205083cc84"
#: What the patch replaces: the call in `_background_worker` that starts the server.
PATCHED_CALL = "websockets.asyncio.server.serve("

LOOPBACK_HOSTS = ("localhost", "127.0.0.1", "::1")
SECRET_PARAM = "secret"


class GuardError(RuntimeError):
    """The server cannot be started safely (no secret beyond 127.0.0.1, or viser is not the version patched)."""


def patched_source() -> str:
    """The upstream source the patch depends on."""
    return inspect.getsource(_infra.WebsockServer._background_worker)


def source_digest() -> str:
    return hashlib.sha256(patched_source().encode()).hexdigest()


def is_loopback(host: str) -> bool:
    """True for an address only this machine can reach (127.0.0.0/8, ::1, localhost)."""
    host = host.strip("[]").lower()
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def split_host(value: str, default_port: int | None = None) -> tuple[str, int | None]:
    """'Name:port' (or '[::1]:port', or a bare name) as (lowercase name, port or `default_port`)."""
    value = value.strip().lower()
    if value.startswith("["):
        name, _, rest = value[1:].partition("]")
        port = rest[1:] if rest.startswith(":") else ""
    elif value.count(":") == 1:
        name, _, port = value.partition(":")
    else:  # a bare name, or a bare IPv6 address
        name, port = value, ""
    if port:
        if not port.isdigit():
            raise ValueError(f"bad port in {value!r}")
        return name, int(port)
    return name, default_port


def new_secret() -> str:
    """A per-launch secret: 128 bits, URL-safe."""
    return secrets.token_urlsafe(16)


@dataclass
class Guard:
    """Who may use one server: the Host names allowed, and the secret (None: loopback only, no secret).

    `allowed_hosts` are names (allowed at the bound port) or 'name:port' (allowed at that port, e.g. the local end
    of an ssh tunnel). The loopback names are always allowed.
    """

    allowed_hosts: Iterable[str] = ()
    secret: str | None = None
    #: Set once viser's server started through the patched `serve` (checked by `guarded_server`).
    active: bool = field(default=False, init=False)
    refused: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        names: set[str] = set(LOOPBACK_HOSTS)
        pairs: set[tuple[str, int]] = set()
        for entry in self.allowed_hosts:
            name, port = split_host(entry)
            if not name:
                raise ValueError(f"empty host name in {entry!r}")
            if port is None:
                names.add(name)
            else:
                pairs.add((name, port))
        self.names = frozenset(names)
        self.pairs = frozenset(pairs)

    def cookie_name(self, port: int) -> str:
        """Per port: cookies ignore ports, and two studios on one machine must not overwrite each other's."""
        return f"studio_secret_{port}"

    def host_allowed(self, host_header: str | None, port: int) -> bool:
        if not host_header:
            return False
        try:
            name, got = split_host(host_header, 80)
        except ValueError:
            return False
        return (name in self.names and got == port) or (name, got) in self.pairs

    def _secret_in(self, request: Request, port: int) -> tuple[bool, bool]:
        """(the query carries the secret, the cookie does)."""
        assert self.secret is not None
        want = self.secret.encode()
        query = dict(parse_qsl(urlsplit(request.path).query))
        in_query = hmac.compare_digest(query.get(SECRET_PARAM, "").encode(), want)
        in_cookie = False
        for header in request.headers.get_all("Cookie"):
            for part in header.split(";"):
                key, _, value = part.strip().partition("=")
                if key == self.cookie_name(port) and hmac.compare_digest(value.encode(), want):
                    in_cookie = True
        return in_query, in_cookie

    def check(self, connection: Any, request: Request) -> Response | None:
        """None to let the request through (to viser); otherwise the refusal to send instead."""
        port = connection.local_address[1]
        host = request.headers.get("Host")
        if not self.host_allowed(host, port):
            return self._refuse(
                connection,
                f"Host {host!r} is not allowed here (DNS rebinding?). Start `studio serve` with "
                "--allow-host NAME to reach it under another name.",
            )
        upgrade = request.headers.get("Upgrade", "").lower() == "websocket"
        if upgrade:
            origin = request.headers.get("Origin")
            if origin is not None and not _same_origin(origin, host or ""):
                return self._refuse(connection, f"websocket from another origin ({origin}) refused")
        if self.secret is None:
            return None
        in_query, in_cookie = self._secret_in(request, port)
        if in_query and not upgrade:
            return self._set_cookie(request, port)
        if in_query or in_cookie:
            return None
        return self._refuse(
            connection,
            "This State Studio needs its secret: open the URL `studio serve` printed (with ?secret=).",
        )

    def _refuse(self, connection: Any, text: str) -> Response:
        self.refused += 1
        return connection.respond(http.HTTPStatus.FORBIDDEN, text + "\n")

    def _set_cookie(self, request: Request, port: int) -> Response:
        """Swap the secret in the URL for a cookie, and reload without it (the secret leaves the address bar)."""
        parts = urlsplit(request.path)
        query = urlencode([(k, v) for k, v in parse_qsl(parts.query) if k != SECRET_PARAM])
        location = (parts.path or "/") + (f"?{query}" if query else "")
        headers = Headers()
        headers["Location"] = location
        headers["Set-Cookie"] = f"{self.cookie_name(port)}={self.secret}; Path=/; HttpOnly; SameSite=Strict"
        headers["Content-Length"] = "0"
        headers["Cache-Control"] = "no-store"
        return Response(http.HTTPStatus.SEE_OTHER, "See Other", headers, b"")


def _same_origin(origin: str, host: str) -> bool:
    parts = urlsplit(origin.strip().lower())
    if parts.scheme not in ("http", "https") or not parts.netloc:
        return False
    default = 443 if parts.scheme == "https" else 80
    try:
        return split_host(parts.netloc, default) == split_host(host, 80 if parts.scheme == "http" else 443)
    except ValueError:
        return False


# --- the patch --------------------------------------------------------------------------------------------------

_real_serve = websockets.asyncio.server.serve
_building = threading.Lock()  # one guarded server is constructed at a time: `_pending` is its guard
_pending: Guard | None = None


def _guarded_serve(handler: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """viser's call of `serve`, with our check in front of its `process_request` (once per port tried)."""
    guard = _pending
    if guard is None:  # a viser server not built by `guarded_server` (a test's bare one): upstream behaviour
        return _real_serve(handler, *args, **kwargs)
    inner = kwargs.pop("process_request", None)

    def process_request(connection: Any, request: Request) -> Response | None:
        refusal = guard.check(connection, request)
        if refusal is not None:
            return refusal
        return inner(connection, request) if inner is not None else None

    guard.active = True
    return _real_serve(handler, *args, process_request=process_request, **kwargs)


class _Forward:
    """A stand-in module: the attributes given, and everything else from the real one."""

    def __init__(self, real: Any, **overrides: Any) -> None:
        self._real = real
        self.__dict__.update(overrides)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._real, name)


def install() -> None:
    """Give viser's server module our `websockets` (idempotent). GuardError when viser is not the one patched."""
    if isinstance(_infra.websockets, _Forward):
        return
    if viser.__version__ != VISER_VERSION or source_digest() != PATCHED_SOURCE_SHA256:
        raise GuardError(
            f"viser {viser.__version__} is installed; studio.app.viser_patches is written for viser "
            f"{VISER_VERSION} (pip install viser=={VISER_VERSION}): refusing to start a server it cannot protect"
        )
    server_mod = _Forward(websockets.asyncio.server, serve=_guarded_serve)
    _infra.websockets = _Forward(websockets, asyncio=_Forward(websockets.asyncio, server=server_mod))


def guarded_server(
    host: str,
    port: int,
    *,
    secret: str | None = None,
    allow_hosts: Iterable[str] = (),
    **kwargs: Any,
) -> tuple[viser.ViserServer, Guard]:
    """A `viser.ViserServer` that refuses other origins and other Host names, and asks for `secret` when given.

    Beyond loopback a secret is required (GuardError otherwise): anyone on the network could connect.
    """
    if not is_loopback(host) and not secret:
        raise GuardError(
            f"refusing to bind {host} without a secret: anyone who can reach it could edit the project"
        )
    names = list(allow_hosts)
    if not is_loopback(host) and host not in ("0.0.0.0", "::", ""):
        names.append(host)  # the address bound is one the browser may use
    guard = Guard(names, secret)
    install()
    global _pending
    with _building:
        _pending = guard
        try:
            server = viser.ViserServer(host=host, port=port, **kwargs)
        finally:
            _pending = None
    if not guard.active:
        server.stop()
        raise GuardError("viser started its server without the patched serve: refusing to run unprotected")
    return server, guard
