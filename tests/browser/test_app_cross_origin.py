"""Attacks from a real browser on a real `studio serve`: a page of another origin tries the studio's websocket, a
file named like HTML is uploaded, and a server started with a secret is opened with and without it."""

from __future__ import annotations

import http.server
import re
import threading
from pathlib import Path

import viser

from studio.project import load_project

EVIL = "<img src=x onerror=alert(1)>.jpg"

#: What the attacker's page runs: connect to the studio as viser's client does, and count what comes back.
PROBE = """
async (url) => {
  const result = {opened: false, messages: 0, bytes: 0, closed: false};
  await new Promise((resolve) => {
    let ws;
    try { ws = new WebSocket(url, ["viser-vVISER_VERSION"]); } catch (e) { result.error = String(e); resolve(); return; }
    ws.binaryType = "arraybuffer";
    ws.onopen = () => { result.opened = true; };
    ws.onmessage = (e) => { result.messages += 1; result.bytes += e.data.byteLength || e.data.length || 0; };
    ws.onclose = () => { result.closed = true; resolve(); };
    setTimeout(resolve, 5000);
  });
  return result;
}
""".replace("VISER_VERSION", viser.__version__)


#: An image the test itself adds, with the same broken src as the names': its onerror is the signal that the page
#: has loaded (and failed) src=x, so any image a name had injected would have fired by then.
CONTROL_IMAGE = """
() => {
  const img = document.createElement("img");
  img.id = "studio-test-control";
  img.onerror = () => { window.__studioControlFailed = true; };
  img.src = "x";
  document.body.appendChild(img);
}
"""


class _Page(http.server.BaseHTTPRequestHandler):
    def do_GET(self) -> None:  # noqa: N802 - http.server's name
        body = b"<!doctype html><title>another site</title><p>nothing to see</p>"
        self.send_response(200)
        self.send_header("Content-Type", "text/html")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args) -> None:
        pass


def _other_site():
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Page)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    return httpd


def test_a_page_of_another_origin_gets_nothing_from_the_websocket(
    make_project, start_server, open_studio, browser
):
    project = make_project(images=2)
    server = start_server(project.root)
    port = int(re.search(r":(\d+)/", server.url).group(1))
    studio = open_studio(server)  # the studio's own page works (and is what the probe is compared with)
    studio.tab("Images")
    studio.see("img0.png")
    own = studio.page.evaluate(PROBE, f"ws://127.0.0.1:{port}/")
    assert own["opened"] and own["messages"] > 0 and own["bytes"] > 1000

    httpd = _other_site()
    try:
        context = browser.new_context()
        page = context.new_page()
        page.goto(f"http://127.0.0.1:{httpd.server_address[1]}/")
        for url in (f"ws://127.0.0.1:{port}/", f"ws://localhost:{port}/"):
            got = page.evaluate(PROBE, url)
            assert not got["opened"] and got["messages"] == 0 and got["bytes"] == 0, (url, got)
        context.close()
    finally:
        httpd.shutdown()
    assert len(load_project(project.root).images) == 2


def test_an_upload_named_like_html_runs_no_script(
    make_project, start_server, open_studio, scratch_dir: Path, helpers
):
    project = make_project(images=1)
    (project.images_dir / "<img src=x onerror=alert(2)>.png").write_bytes(
        b"not an image"
    )  # dropped in by hand
    server = start_server(project.root)
    studio = open_studio(server)
    alerts: list[str] = []
    studio.page.on("dialog", lambda d: (alerts.append(d.message), d.dismiss()))
    studio.tab("Images")
    studio.see("image(s) left out")  # the hand-dropped file's problem line, in the Images tab's markdown
    upload = scratch_dir / EVIL
    upload.write_bytes(helpers.png(77))
    studio.upload(upload)
    studio.notification("Added 1 image")
    studio.see("onerror=alert(2)", timeout=10_000)  # shown as text
    # The positive signal: a control image of our own with the same broken src, put in once the names are shown.
    # When its onerror has run, an image injected by a name (rendered before it) would have failed and run its
    # script too; an alert blocks the page, so the wait below returns only after the dialog handler has run.
    studio.page.evaluate(CONTROL_IMAGE)
    studio.page.wait_for_function("window.__studioControlFailed === true")
    assert studio.page.locator("img[src='x']:not(#studio-test-control)").count() == 0
    assert alerts == []
    studio.shot("escaped")


def test_a_server_with_a_secret_opens_only_with_it(make_project, start_server, open_studio, browser):
    project = make_project(images=1)
    server = start_server(project.root, args=("--secret",))
    assert "?secret=" in server.url
    studio = open_studio(server)  # the printed URL: the cookie is set and the websocket opens
    studio.tab("Images")
    studio.see("img0.png")
    assert "secret" not in studio.page.url  # swapped for a cookie, out of the address bar
    studio.page.reload()  # the cookie alone is enough from now on
    studio.tab("Images")
    studio.see("img0.png")

    bare = server.url.split("?")[0]
    context = browser.new_context()
    page = context.new_page()
    response = page.goto(bare)
    assert response is not None and response.status == 403
    assert "needs its secret" in page.content()
    page.goto(server.url.replace("secret=", "secret=wrong"))
    assert page.get_by_role("tab", name="Images").count() == 0
    context.close()
