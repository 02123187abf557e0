"""Who may talk to the studio's server (studio.app.viser_patches), on a real viser server: the websocket's Origin,
the Host header (DNS rebinding), the per-launch secret and its cookie, the pin to viser 1.1.1, and `studio serve`'s
refusals."""

from __future__ import annotations

import base64
import http.client
import os
import re
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import viser
import websockets.sync.client
import zstandard

from studio.app import viser_patches
from studio.app.viser_patches import Guard, GuardError, guarded_server

REPO = Path(__file__).resolve().parents[1]


def request(port: int, path: str = "/", *, host: str | None = None, headers: dict[str, str] | None = None):
    """One raw HTTP request with exactly the Host we say (http.client would otherwise write its own)."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    conn.putrequest("GET", path, skip_host=True, skip_accept_encoding=True)
    conn.putheader("Host", host if host is not None else f"127.0.0.1:{port}")
    for k, v in (headers or {}).items():
        conn.putheader(k, v)
    conn.endheaders()
    resp = conn.getresponse()
    body = resp.read()
    conn.close()
    return resp.status, dict(resp.getheaders()), body


def upgrade(port: int, origin: str | None, *, host: str | None = None, cookie: str | None = None, path="/"):
    """A browser's websocket handshake; returns the HTTP status (101: the websocket opened)."""
    headers = {
        "Upgrade": "websocket",
        "Connection": "Upgrade",
        "Sec-WebSocket-Key": base64.b64encode(os.urandom(16)).decode(),
        "Sec-WebSocket-Version": "13",
        "Sec-WebSocket-Protocol": f"viser-v{viser.__version__}",
    }
    if origin is not None:
        headers["Origin"] = origin
    if cookie is not None:
        headers["Cookie"] = cookie
    return request(port, path, host=host, headers=headers)[0]


def gui_state(port: int, origin: str, cookie: str | None = None) -> bytes:
    """What a websocket client receives first: viser's replay of the GUI (empty bytes when refused)."""
    headers = {"Cookie": cookie} if cookie else None
    try:
        with websockets.sync.client.connect(
            f"ws://127.0.0.1:{port}/",
            origin=origin,
            subprotocols=[f"viser-v{viser.__version__}"],
            additional_headers=headers,
            open_timeout=10,
        ) as ws:
            data = ws.recv(timeout=10)
    except websockets.exceptions.InvalidStatus:
        return b""
    assert isinstance(data, bytes)
    frame = data.find(b"\x28\xb5\x2f\xfd")  # viser's messages are zstd frames after a small header
    return zstandard.ZstdDecompressor().decompressobj().decompress(data[frame:]) if frame >= 0 else data


@pytest.fixture
def make_server():
    started = []

    def make(**kw):
        server, guard = guarded_server("127.0.0.1", 0, verbose=False, **kw)
        server.gui.add_markdown("secret project at /home/someone/kitchen")
        started.append(server)
        return server, guard

    yield make
    for s in started:
        s.stop()


def test_pinned_to_viser_1_1_1_and_the_patched_code():
    """An upgrade of viser must fail here, loudly, before it silently leaves the server open."""
    assert viser.__version__ == viser_patches.VISER_VERSION == "1.1.1"
    source = viser_patches.patched_source()
    assert viser_patches.PATCHED_CALL in source, "viser no longer starts its server where we patch it"
    assert "process_request=" in source and "port_attempt += 1" in source
    assert viser_patches.source_digest() == viser_patches.PATCHED_SOURCE_SHA256, (
        "viser's WebsockServer._background_worker changed: re-read it and update studio/app/viser_patches.py"
    )


def test_nothing_else_touches_viser_internals():
    """All patches live in one module: the rest of the studio uses viser's public API only."""
    pattern = re.compile(r"viser\.infra|_infra\.|websockets\.asyncio\.server\.serve")
    offenders = [
        str(p.relative_to(REPO))
        for p in (REPO / "studio").rglob("*.py")
        if p.name != "viser_patches.py" and pattern.search(p.read_text())
    ]
    assert offenders == []


def test_other_origins_get_no_websocket_and_no_gui_state(make_server):
    server, guard = make_server()
    port = server.get_port()
    own = f"http://127.0.0.1:{port}"
    assert upgrade(port, own) == 101
    assert upgrade(port, f"http://localhost:{port}", host=f"localhost:{port}") == 101
    for other in (
        f"http://127.0.0.1:{port + 1}",  # another localhost port
        f"http://localhost:{port}",  # another name than the page's Host
        "http://evil.example",
        "null",  # a sandboxed iframe or a file:// page
        f"ws://127.0.0.1:{port}",
    ):
        assert upgrade(port, other) == 403, other
    assert b"kitchen" in gui_state(port, own)
    assert gui_state(port, "http://127.0.0.1:1") == b""
    assert guard.refused >= 6


def test_the_port_actually_bound_is_the_one_checked(make_server):
    """viser moves to the next port when one is taken: the Host must name the port it got, not the one asked."""
    first, _ = make_server()
    taken = first.get_port()
    second, _ = guarded_server("127.0.0.1", taken, verbose=False)
    try:
        port = second.get_port()
        assert port != taken
        assert upgrade(port, f"http://127.0.0.1:{port}") == 101
        assert upgrade(port, f"http://127.0.0.1:{taken}", host=f"127.0.0.1:{taken}") == 403
    finally:
        second.stop()


def test_dns_rebinding_host_is_refused(make_server):
    server, _ = make_server(allow_hosts=["studio.lan", "tunnel.local:9000"])
    port = server.get_port()
    assert request(port)[0] == 200
    assert request(port, host=f"localhost:{port}")[0] == 200
    assert request(port, host=f"[::1]:{port}")[0] == 200
    assert request(port, host=f"studio.lan:{port}")[0] == 200
    assert request(port, host="tunnel.local:9000")[0] == 200  # an ssh tunnel's local end, named explicitly
    for bad in (f"evil.example:{port}", f"127.0.0.1:{port + 1}", "tunnel.local"):
        status, _, body = request(port, host=bad)
        assert status == 403, bad
        assert b"<html" not in body.lower()
    for malformed in (
        "",
        f"studio.lan:{port}x",
    ):  # not a Host at all: a bad request (tests/test_guard_headers.py)
        status, _, body = request(port, host=malformed)
        assert status == 400, malformed
        assert b"<html" not in body.lower()
    assert upgrade(port, f"http://evil.example:{port}", host=f"evil.example:{port}") == 403


def test_secret_sets_a_strict_cookie_that_opens_the_websocket(make_server):
    server, guard = make_server(secret="s3cret-token")
    port = server.get_port()
    own = f"http://127.0.0.1:{port}"
    assert request(port)[0] == 403
    assert upgrade(port, own) == 403
    status, headers, _ = request(port, "/?a=1&secret=wrong")
    assert status == 403
    status, headers, _ = request(port, "/?a=1&secret=s3cret-token")
    assert status == 303 and headers["Location"] == "/?a=1"
    cookie = headers["Set-Cookie"]
    assert "SameSite=Strict" in cookie and "HttpOnly" in cookie
    pair = cookie.split(";")[0]
    assert pair == f"{guard.cookie_name(port)}=s3cret-token"
    assert request(port, headers={"Cookie": pair})[0] == 200
    assert upgrade(port, own, cookie=pair) == 101
    assert upgrade(port, own, cookie=f"{guard.cookie_name(port)}=wrong") == 403
    assert upgrade(port, own, cookie=f"{guard.cookie_name(port + 1)}=s3cret-token") == 403
    # The cookie does not excuse another origin: SameSite ignores ports, the Origin check does not.
    assert upgrade(port, f"http://127.0.0.1:{port + 1}", cookie=pair) == 403
    assert b"kitchen" in gui_state(port, own, cookie=pair)
    assert gui_state(port, own) == b""


def test_beyond_loopback_a_secret_is_required():
    with pytest.raises(GuardError, match="without a secret"):
        guarded_server("0.0.0.0", 0, verbose=False)
    with pytest.raises(GuardError):
        from studio.app.server import serve

        serve(None, host="0.0.0.0", port=0)


def test_a_bare_viser_server_is_left_as_upstream_made_it():
    """Only servers built by guarded_server are guarded (the simulator's tests build their own)."""
    viser_patches.install()
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        port = server.get_port()
        assert upgrade(port, "http://elsewhere.example") == 101
    finally:
        server.stop()


def test_guard_parses_hosts():
    g = Guard(["Studio.LAN", "[::1]:9000"])
    assert g.host_allowed("studio.lan:8080", 8080) and g.host_allowed("STUDIO.lan:8080", 8080)
    assert g.host_allowed("[::1]:9000", 8080) and not g.host_allowed("[::1]:9001", 8080)
    assert g.host_allowed("localhost:8080", 8080) and not g.host_allowed("localhost", 8080)
    assert not g.host_allowed(None, 8080) and not g.host_allowed("a:b:c", 8080)


def _serve(args: list[str], env: dict[str, str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "studio", "serve", "--no-robot", *args],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _first_url(proc: subprocess.Popen, timeout: float = 90) -> str:
    found: list[str] = []
    lines: list[str] = []
    done = threading.Event()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            m = re.search(r"State Studio at (http://\S+)", line)
            if m and not found:
                found.append(m.group(1))
                done.set()
        done.set()

    threading.Thread(target=pump, daemon=True).start()
    done.wait(timeout)
    assert found, "".join(lines)
    return found[0]


def test_serve_beyond_loopback_prints_a_secret_url(tmp_path: Path):
    env = dict(os.environ, STUDIO_HOME=str(tmp_path / "home"), PYTHONPATH=str(REPO))
    proc = _serve(["--host", "0.0.0.0", "--port", "0", "--allow-host", "studio.lan"], env)
    try:
        url = _first_url(proc)
        m = re.fullmatch(r"http://studio\.lan:(\d+)/\?secret=([\w-]{20,})", url)
        assert m, url
        port = int(m.group(1))
        assert request(port, host=f"studio.lan:{port}")[0] == 403
        status, headers, _ = request(port, f"/?secret={m.group(2)}", host=f"studio.lan:{port}")
        assert status == 303 and "SameSite=Strict" in headers["Set-Cookie"]
        assert request(port, f"/?secret={m.group(2)}", host=f"elsewhere:{port}")[0] == 403
    finally:
        proc.terminate()
        proc.wait(10)


def test_serve_refuses_a_malformed_allow_host(tmp_path: Path):
    env = dict(os.environ, STUDIO_HOME=str(tmp_path / "home"), PYTHONPATH=str(REPO))
    out = subprocess.run(
        [sys.executable, "-m", "studio", "serve", "--no-robot", "--allow-host", "name:port"],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2 and "bad port" in out.stderr


def test_the_upload_patch_is_pinned_and_the_page_carries_the_shim():
    """on_each_upload relies on GuiApi._finish_file_upload setting the value on the event loop (viser 1.1.1)."""
    assert viser_patches.upload_source_digest() == viser_patches.UPLOAD_SOURCE_SHA256
    server, _ = guarded_server("127.0.0.1", 0, verbose=False)
    try:
        status, headers, body = request(server.get_port(), "/")
        assert status == 200 and headers["Content-Type"].startswith("text/html")
        assert b"__studioUploadsSent" in body and b"</head>" in body  # the shim, in viser's own page
        status, _, asset = request(server.get_port(), "/index.html?x=1")
        assert status == 200 and asset == body
    finally:
        server.stop()


def test_the_page_shim_is_pinned_to_the_client_sources_it_leans_on():
    """The page shim reads viser's tabs, text boxes, hotkeys and notifications from the page: a client that renders
    them differently must fail here, not silently let label keys act from every tab."""
    from studio.app import viser_page

    assert viser_page.client_source_digests() == viser_page.CLIENT_SOURCES_SHA256
    server, _ = guarded_server("127.0.0.1", 0, verbose=False)
    try:
        _, _, body = request(server.get_port(), "/")
        assert viser_page.CHANNEL_LABEL.encode() in body and b"__studioKeysHeld" in body
        assert b"__CHANNEL__" not in body and b"__KEYS__" not in body  # its constants are filled in
    finally:
        server.stop()


def test_a_client_that_leaves_mid_handshake_is_one_warning_line_not_a_traceback():
    """Under load a page gives up on a slow handshake: websockets logs "opening handshake failed" with a
    ConnectionClosedError (no close frame), which the log filter turns into one line (a browser test once failed on
    that traceback in the server's log)."""
    import logging

    from websockets.exceptions import ConnectionClosedError

    try:
        raise ConnectionClosedError(None, None)
    except ConnectionClosedError:
        record = logging.LogRecord(
            "studio.app.server.websockets",
            logging.ERROR,
            __file__,
            1,
            "opening handshake failed",
            (),
            sys.exc_info(),
        )
    assert viser_patches._QuietBadRequests().filter(record)
    assert record.exc_info is None and record.levelname == "WARNING"
    assert record.getMessage().startswith("a client left during the handshake: ConnectionClosedError")
