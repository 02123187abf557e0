"""Every patch of viser, in one module: who may talk to the studio's server, and uploads of many files at once.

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
import logging
import queue
import secrets
import threading
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import parse_qsl, urlencode, urlsplit

import viser
import viser._gui_api as _gui_api
import viser._messages as _messages
import viser.infra._infra as _infra
import websockets
import websockets.asyncio.server
from websockets.datastructures import Headers, MultipleValuesError
from websockets.exceptions import ConnectionClosed, InvalidMessage
from websockets.http11 import Request, Response

from studio.app.http_headers import malformed_headers
from studio.app.viser_page import UPLOAD_SHIM_JS, page_shim_js  # the page's shims: their text, and their pins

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
        """None to let the request through (to viser); otherwise the refusal to send instead: 400 for a malformed
        or repeated Host or Origin header (or any repeated header read here), 403 for one not allowed."""
        try:
            problem = malformed_headers(request)
            if problem is not None:
                return self._refuse(connection, problem, http.HTTPStatus.BAD_REQUEST)
            return self._check(connection, request)
        except (
            MultipleValuesError
        ) as err:  # Headers.get of a header sent twice: a 400, not a 500 and a traceback
            return self._refuse(connection, f"header {err} sent more than once", http.HTTPStatus.BAD_REQUEST)

    def _check(self, connection: Any, request: Request) -> Response | None:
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

    def _refuse(
        self, connection: Any, text: str, status: http.HTTPStatus = http.HTTPStatus.FORBIDDEN
    ) -> Response:
        self.refused += 1
        return connection.respond(status, text + "\n")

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


class _QuietBadRequests(logging.Filter):
    """One warning line, without the traceback, for what a client alone can cause: websockets' "opening handshake
    failed" for a request that is not valid HTTP or a client that left mid-handshake (a control byte in a header, a broken request line; websockets
    closes it before any `process_request` sees it), and "connection handler failed" when the bytes of a
    websocket message are not a viser message (raised in viser's `_message_consumer`, which ends that connection).
    Anyone who reaches the port could otherwise flood the log with tracebacks."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        if isinstance(exc, InvalidMessage):
            cause = exc.__cause__ or exc
            self._one_line(record, "refused a request that is not valid HTTP: %s", cause)
        elif isinstance(exc, (ConnectionError, ConnectionClosed, TimeoutError)) and (
            record.msg == "opening handshake failed"
        ):  # a page that gave up on a slow handshake (a busy machine): "no close frame received or sent"
            self._one_line(record, "a client left during the handshake: %s", exc)
        elif exc is not None and _raised_in(exc, "_message_consumer"):
            self._one_line(
                record, "closed a websocket whose client sent bytes that are not a viser message: %s", exc
            )
        return True

    @staticmethod
    def _one_line(record: logging.LogRecord, text: str, exc: BaseException) -> None:
        record.msg, record.args = text, (f"{type(exc).__name__}: {exc}"[:200],)
        record.exc_info, record.exc_text = None, None
        record.levelno, record.levelname = logging.WARNING, "WARNING"


def _raised_in(exc: BaseException, function: str) -> bool:
    """Whether `exc` went through viser's function of that name (in viser/infra/_infra.py)."""
    tb = exc.__traceback__
    while tb is not None:
        code = tb.tb_frame.f_code
        if code.co_name == function and code.co_filename == _infra.__file__:
            return True
        tb = tb.tb_next
    return False


_server_log = logging.getLogger("studio.app.server.websockets")
_server_log.addFilter(_QuietBadRequests())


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
        page = shimmed_index(request)  # the page with the upload shim (below)
        if page is not None:
            return page
        return inner(connection, request) if inner is not None else None

    guard.active = True
    kwargs.setdefault("logger", _server_log)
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


# --- uploads: many files through one chooser, and files dropped on the page --------------------------------------
#
# viser 1.1.1's upload button reads `input.files[0]`, has no `multiple` and no drop handler. Two ways out: a patched
# client build (viser's client is a React/Vite app: node, a full `npm install` and a build that must be redone and
# shipped for every viser release, with its bundle in our tree), or a shim. We use a shim, because it stays small
# and reviewable and leans only on two stable facts of the client: the hidden `<input type=file id=file_upload_UUID>`
# whose React `onChange` uploads `files[0]`, and the button `id=UUID` that is disabled while an upload runs.
#
# - `UPLOAD_SHIM_JS` is put into the served index.html. It sets `multiple` on the studio's image input (the one whose
#   `accept` names `image/`), catches a change that carries several files before React sees it, and feeds them to
#   the same input one at a time (a DataTransfer of one file, then a `change` event) without waiting for the one
#   before to finish: viser's `upload()` (components/UploadButton.tsx) takes each file as the change comes, with
#   its own transfer id, so the files travel at once. It tells the server "batch|N" first (the page shim's channel)
#   so the server shows one "12 of 30" line, and hides viser's notice per file (their shared progress state leaves
#   all but the last spinning). Files dropped anywhere on the page go the same way, with the page marked as a drop
#   zone while they are dragged over it. viser's own upload path then carries each file (chunks, size limits):
#   nothing new is parsed on the server.
# - On the server, viser sets the handle's value and then runs the `on_upload` callbacks in its thread pool, so a
#   callback reading `handle.value` can see the NEXT file when two finish close together. `on_each_upload` reads
#   the value in a message handler that viser calls right after its own, on its event loop, in message order, and
#   hands each file to one worker thread: no file is lost or taken twice, and they are added in order.
# `tests/test_viser_patches.py` pins the source of `GuiApi._finish_file_upload` this relies on.

#: sha256 of `inspect.getsource(GuiApi._finish_file_upload)` in viser 1.1.1: `on_each_upload` relies on it setting
#: the handle's value on the event loop before it returns.
UPLOAD_SOURCE_SHA256 = "34e0339a8c08fc18b7fedf167b0acb100e250ba0b80f64c81703c50f9889d3bb"
UPLOAD_BATCH_IDLE_S = 2.0  # a batch ends when no file came for this long and none is on its way

_INDEX_HTML = Path(viser.__file__).parent / "client" / "build" / "index.html"
_index_cache: dict[str, bytes] = {}


def shimmed_index(request: Request) -> Response | None:
    """viser's index.html with the upload and page shims in its head, for a page request of "/" (None for anything
    else)."""
    if request.headers.get("Upgrade", "").lower() == "websocket":
        return None
    if urlsplit(request.path).path not in ("/", "/index.html"):
        return None
    body = _index_cache.get("page")
    if body is None:
        html = _INDEX_HTML.read_text(encoding="utf-8")
        if "</head>" not in html:
            return None  # an unexpected page: serve viser's own rather than a broken one
        shims = f"<script>{UPLOAD_SHIM_JS}</script><script>{page_shim_js()}</script>"
        body = html.replace("</head>", shims + "</head>", 1).encode()
        _index_cache["page"] = body
    headers = Headers()
    headers["Content-Type"] = "text/html; charset=utf-8"
    headers["Content-Length"] = str(len(body))
    headers["Cache-Control"] = "no-store"
    return Response(http.HTTPStatus.OK, "OK", headers, body)


def upload_source_digest() -> str:
    return hashlib.sha256(inspect.getsource(_gui_api.GuiApi._finish_file_upload).encode()).hexdigest()


def _next_file(files: queue.Queue, in_flight: set[str]) -> tuple[Any, Any]:
    """The next file of this batch; queue.Empty once none came for UPLOAD_BATCH_IDLE_S and none is on its way."""
    waited = 0.0
    while True:
        try:
            return files.get(timeout=UPLOAD_BATCH_IDLE_S)
        except queue.Empty:
            waited += UPLOAD_BATCH_IDLE_S
            if not in_flight or waited > 120:
                raise


def _drop_upload_notice(server: viser.ViserServer, client_id: Any, transfer_uuid: str) -> None:
    """Take viser's own notice of one finished upload off the page ("upload-" + its transfer id, as
    components/UploadButton.tsx names it): many files at once would otherwise fill Mantine's ten places (and
    its queue) with notices — some left spinning — and the studio's own one line for the batch would wait behind
    them."""
    client = server.get_clients().get(client_id)
    if client is not None:
        client._websock_connection.queue_message(
            _messages.RemoveNotificationMessage(f"upload-{transfer_uuid}")
        )


def on_each_upload(
    server: viser.ViserServer,
    handle: Any,
    each: Callable[[Any, Any], Any],
    done: Callable[[Any, list[Any]], None] | None = None,
) -> threading.Thread:
    """Call `each(client, UploadedFile)` for every file uploaded through `handle`, in order, on one worker thread;
    then `done(client, [what each returned])` once no file came for UPLOAD_BATCH_IDLE_S (one notice per batch)."""
    if viser.__version__ != VISER_VERSION or upload_source_digest() != UPLOAD_SOURCE_SHA256:
        raise GuardError(
            f"viser {viser.__version__}: studio.app.viser_patches.on_each_upload is written for viser {VISER_VERSION}"
        )
    gui = server.gui
    files: queue.Queue = queue.Queue()
    seen = {"stamp": handle.update_timestamp}
    uuid = handle._impl.uuid

    in_flight: set[str] = set()

    def finished(client_id: Any, message: Any) -> None:
        """On viser's event loop, right after viser's own handler of the same message."""
        if message.source_component_uuid != uuid:
            return
        if message.transfer_uuid in gui._current_file_upload_states:
            in_flight.add(message.transfer_uuid)  # started: the batch is not over yet
            return
        in_flight.discard(message.transfer_uuid)
        _drop_upload_notice(server, client_id, message.transfer_uuid)
        if handle.update_timestamp == seen["stamp"]:
            return  # dropped by viser (a size mismatch): nothing new
        seen["stamp"] = handle.update_timestamp
        files.put((client_id, handle.value))

    gui._websock_interface.register_handler(_messages.FileTransferPart, finished)
    gui._websock_interface.register_handler(_messages.FileTransferStartUpload, finished)

    def work() -> None:
        while True:
            client_id, file = files.get()
            results = []
            while True:
                client = server.get_clients().get(client_id)
                try:
                    results.append(each(client, file))
                except Exception:  # a bug in `each` must not stop the uploads after it
                    traceback.print_exc()
                try:
                    client_id, file = _next_file(files, in_flight)
                except queue.Empty:
                    break
            if done is not None:
                done(server.get_clients().get(client_id), results)

    thread = threading.Thread(target=work, name="studio-uploads", daemon=True)
    thread.start()
    return thread


# --- GUI values: checked before viser's handler of a client's update ---------------------------------------------
#
# viser 1.1.1's `GuiApi._handle_gui_updates` (registered for GuiUpdateMessage on the GuiApi's websocket interface)
# sets every attribute the message names on the handle's state, casting the value with `type(current)(sent)`, and
# then runs the callbacks. `guard_gui_updates` puts a check in front of it in that registry — the one place every
# client's update passes — so a refused update reaches neither viser's cast nor any callback
# (studio.app.gui_guard says what is refused, and why).

#: sha256 of `inspect.getsource(GuiApi._handle_gui_updates)` in viser 1.1.1: the handler the check is put in front of.
GUI_UPDATE_SOURCE_SHA256 = "98bff2504661cbbbd926ca64dc795c65dd92c5bba38d3b4ef62fcafb3bbf6d32"


def gui_update_source_digest() -> str:
    return hashlib.sha256(inspect.getsource(_gui_api.GuiApi._handle_gui_updates).encode()).hexdigest()


def guard_gui_updates(gui: Any, allow: Callable[[Any, Any], bool]) -> None:
    """Run `allow(handle, updates)` before viser handles a client's update of an input on `gui` (a GuiApi, e.g.
    `server.gui`); False drops the message there. Idempotent; GuardError when viser is not the one patched."""
    if viser.__version__ != VISER_VERSION or gui_update_source_digest() != GUI_UPDATE_SOURCE_SHA256:
        raise GuardError(
            f"viser {viser.__version__}: studio.app.viser_patches.guard_gui_updates is written for viser "
            f"{VISER_VERSION}: refusing to run a server whose GUI values are not checked"
        )
    if getattr(gui, "_studio_guarded", False):
        return
    handlers = gui._websock_interface._incoming_handlers.get(_messages.GuiUpdateMessage, [])
    upstream = gui._handle_gui_updates
    if upstream not in handlers:
        raise GuardError("viser's GUI update handler is not where it was: refusing to run unchecked")

    async def checked(client_id: Any, message: Any) -> None:
        if not isinstance(message.uuid, str):
            return  # no handle has it (and viser's lookup of an unhashable one would raise)
        handle = gui._gui_input_handle_from_uuid.get(message.uuid, None)
        if handle is not None and not allow(handle, message.updates):
            return
        await upstream(client_id, message)

    handlers[handlers.index(upstream)] = checked
    gui._studio_guarded = True


def drop_share_requests(server: viser.ViserServer) -> None:
    """Unregister viser's handlers of a client's ShareUrlRequest / ShareUrlDisconnect: the studio hides the share
    button, but any connected client could still ask the server to open a public tunnel (share.viser.studio)."""
    for kind in (_messages.ShareUrlRequest, _messages.ShareUrlDisconnect):
        server._websock_server._incoming_handlers.pop(kind, None)
