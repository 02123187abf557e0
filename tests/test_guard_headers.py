"""Malformed or repeated Host and Origin headers, sent over a raw socket to a real guarded server: answered 400 by
the guard, with no traceback in the server's log (anyone who reaches the port could otherwise flood it)."""

from __future__ import annotations

import base64
import logging
import os
import socket

import pytest
import viser

from studio.app.viser_patches import guarded_server


def raw_request(port: int, header_lines: list[str]) -> int:
    """Send one request with exactly these header lines; the status code of the answer."""
    head = "GET / HTTP/1.1\r\n" + "".join(f"{line}\r\n" for line in header_lines) + "\r\n"
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        sock.sendall(head.encode("latin-1"))
        data = b""
        while b"\r\n\r\n" not in data:
            chunk = sock.recv(65536)
            if not chunk:
                break
            data += chunk
        if not data.startswith(b"HTTP/1.1 101"):  # a refusal or a page: read it to its end, as a browser does
            while sock.recv(65536):
                pass
    status_line = data.split(b"\r\n", 1)[0].decode("latin-1").split()
    return int(status_line[1]) if len(status_line) > 1 else 0  # 0: closed without an answer


def upgrade_lines() -> list[str]:
    return [
        "Upgrade: websocket",
        "Connection: Upgrade",
        f"Sec-WebSocket-Key: {base64.b64encode(os.urandom(16)).decode()}",
        "Sec-WebSocket-Version: 13",
        f"Sec-WebSocket-Protocol: viser-v{viser.__version__}",
    ]


def _ours(caplog, port: int) -> list[logging.LogRecord]:
    """The records about this server's connections (websockets tags them with the connection), or from no server
    at all: another test's server, still closing its connections, logs into the same capture."""
    out = []
    for r in caplog.records:
        ws = getattr(r, "websocket", None)
        try:
            local = ws.local_address[1] if ws is not None else None
        except (AttributeError, OSError, TypeError):
            local = None
        if ws is None or local in (port, None):
            out.append(r)
    return out


@pytest.fixture
def port():
    server, _guard = guarded_server("127.0.0.1", 0, verbose=False)
    try:
        yield server.get_port()
    finally:
        server.stop()


def test_malformed_and_repeated_headers_are_400_without_a_traceback(port, caplog, capfd):
    caplog.set_level(logging.DEBUG)
    own = f"127.0.0.1:{port}"
    origin = f"http://{own}"
    bad = {
        "two Host": [f"Host: {own}", f"Host: {own}"],
        "two Host, one foreign": [f"Host: {own}", "Host: evil.example"],
        "no Host": [],
        "Host with a space": [f"Host: 127.0.0.1 :{port}"],
        "Host not ASCII": [f"Host: hôst:{port}"],
        "Host with a huge port": ["Host: 127.0.0.1:99999999"],
        "Host with a path": [f"Host: {own}/x"],
        "two Origin, websocket": [f"Host: {own}", f"Origin: {origin}", f"Origin: {origin}", *upgrade_lines()],
        "two Origin, page": [f"Host: {own}", f"Origin: {origin}", "Origin: http://evil.example"],
        "Origin with a path": [f"Host: {own}", f"Origin: {origin}/page", *upgrade_lines()],
        "Origin without a host": [f"Host: {own}", "Origin: http://", *upgrade_lines()],
        "Origin as script": [f"Host: {own}", "Origin: javascript:alert(1)", *upgrade_lines()],
        "two Upgrade": [f"Host: {own}", f"Origin: {origin}", "Upgrade: websocket", *upgrade_lines()],
    }
    answers = {name: raw_request(port, lines) for name, lines in bad.items()}
    assert answers == {name: 400 for name in bad}
    # Well-formed requests are answered as before: the page, a websocket, another origin refused.
    assert raw_request(port, [f"Host: {own}"]) == 200
    assert raw_request(port, [f"Host: {own}", f"Origin: {origin}", *upgrade_lines()]) == 101
    assert raw_request(port, [f"Host: {own}", "Origin: http://evil.example", *upgrade_lines()]) == 403
    assert raw_request(port, [f"Host: {own}", "Origin: null", *upgrade_lines()]) == 403
    assert raw_request(port, ["Host: evil.example"]) == 403
    # Not HTTP at all (websockets' parser refuses it before the guard sees it): closed, logged in one line.
    assert raw_request(port, [f"Host: 127.0.0.1\x01:{port}"]) == 0
    for _ in range(100):  # its log line is written just after the connection closes
        if any("not valid HTTP" in r.getMessage() for r in caplog.records):
            break
        socket.create_connection(("127.0.0.1", port), timeout=10).close()  # a round trip to the server's loop
    assert any("not valid HTTP" in r.getMessage() for r in caplog.records)
    err = capfd.readouterr().err
    with_traceback = [
        r
        for r in _ours(caplog, port)
        if (r.levelno >= logging.INFO and r.exc_info) or r.levelno >= logging.ERROR
    ]
    shown = [(r.getMessage(), r.exc_info and repr(r.exc_info[1])) for r in with_traceback]
    assert "Traceback" not in err and with_traceback == [], (err[-2000:], shown[:3])


def test_websocket_bytes_that_are_not_viser_messages_close_it_with_one_line(port, caplog, capfd):
    import msgspec
    import websockets.sync.client

    caplog.set_level(logging.WARNING)
    payloads = [
        b"garbage",
        "a text frame",
        msgspec.msgpack.encode({"no": "type"}),
        msgspec.msgpack.encode({"type": "NoSuchMessage"}),
        msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": "x"}),
    ]
    for payload in payloads:
        with websockets.sync.client.connect(
            f"ws://127.0.0.1:{port}/", subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10
        ) as ws:
            ws.send(payload)
            with pytest.raises(websockets.exceptions.ConnectionClosedError):
                while True:
                    ws.recv(timeout=10)  # the server ends this connection (and only this one)

    def lines() -> list[logging.LogRecord]:
        return [r for r in caplog.records if "not a viser message" in r.getMessage()]

    for _ in range(100):  # each line is written as its connection ends
        if len(lines()) == len(payloads):
            break
        socket.create_connection(("127.0.0.1", port), timeout=10).close()
    assert len(lines()) == len(payloads) and all(r.levelno == logging.WARNING for r in lines())
    err = capfd.readouterr().err
    with_traceback = [
        r
        for r in _ours(caplog, port)
        if (r.levelno >= logging.INFO and r.exc_info) or r.levelno >= logging.ERROR
    ]
    shown = [(r.getMessage(), r.exc_info and repr(r.exc_info[1])) for r in with_traceback]
    assert "Traceback" not in err and with_traceback == [], (err[-2000:], shown[:3])
