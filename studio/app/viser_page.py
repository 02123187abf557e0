"""The page viser serves, with the studio's two shims in its head: their JavaScript, and the pins of the viser client
sources they lean on (studio.app.viser_patches serves the page; this module is only its text, so the patch module
stays about patching).

Upload shim: many files through one chooser or dropped on the page, sent at once (see viser_patches' upload notes).
Page shim: keys where you look, clicks on the grid, messages on screen (below).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import viser

from studio.app.text_merge import PUSH_MARK

UPLOAD_SHIM_JS = r"""
(() => {
  const ours = new WeakSet();
  const isStudioInput = (el) =>
    el instanceof HTMLInputElement && el.type === "file" && (el.accept || "").includes("image/");
  const mark = () => document.querySelectorAll("input[type=file]").forEach((el) => {
    if (isStudioInput(el) && !el.multiple) el.multiple = true;
  });
  new MutationObserver(mark).observe(document.documentElement, { childList: true, subtree: true });
  const waiting = [];
  let running = false;
  const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
  const SPACING_MS = 15;
  async function pump(input) {
    if (running) return;
    running = true;
    try {
      while (waiting.length) {  // one after another without waiting for each to finish: viser takes them at once
        const file = waiting.shift();
        const one = new DataTransfer();
        one.items.add(file);
        input.files = one.files;
        const event = new Event("change", { bubbles: true });
        ours.add(event);
        input.dispatchEvent(event);
        window.__studioUploadsSent = (window.__studioUploadsSent || 0) + 1;
        await sleep(SPACING_MS);
      }
    } finally {
      running = false;
    }
  }
  const send = (input, files) => {
    if (window.__studioSend) window.__studioSend("batch", String(files.length));  // the server's "12 of 30"
    waiting.push(...files);
    pump(input);
  };
  // viser's own notice per file ("Uploading a.png (1.2K)") would stack 30 of them, some left spinning: the server's
  // one progress line stands for them all (and the server takes each off the page once its file is in).
  const perFile = /^Uploading .* \(\d+(\.\d+)?[BKMGTP]\)$/;
  new MutationObserver(() => {
    for (const title of document.querySelectorAll(".mantine-Notification-title")) {
      if (perFile.test(title.textContent.trim())) {
        const root = title.closest(".mantine-Notification-root");
        if (root && root.style.display !== "none") root.style.display = "none";
      }
    }
  }).observe(document.documentElement, { childList: true, subtree: true, characterData: true });
  // A highlighted drop zone while files are dragged over the page.
  const zone = document.createElement("style");
  zone.textContent = `html[data-studio-dropping]::after { content: "Drop the files to add them to the project";
    position: fixed; inset: 12px; z-index: 9999; border: 4px dashed #2860dc; border-radius: 12px;
    background: rgba(40, 96, 220, .08); color: #2860dc; font: 600 22px system-ui, sans-serif;
    display: flex; align-items: center; justify-content: center; pointer-events: none; }`;
  document.head.appendChild(zone);
  let dragDepth = 0;
  const dropping = (on) => {
    if (on) document.documentElement.setAttribute("data-studio-dropping", "");
    else document.documentElement.removeAttribute("data-studio-dropping");
  };
  window.addEventListener("change", (e) => {
    const input = e.target;
    if (ours.has(e) || !isStudioInput(input) || !input.files || input.files.length < 2) return;
    e.stopImmediatePropagation();
    send(input, Array.from(input.files));
  }, true);
  const hasFiles = (e) => e.dataTransfer && Array.from(e.dataTransfer.types || []).includes("Files");
  window.addEventListener("dragover", (e) => { if (hasFiles(e)) { e.preventDefault(); dropping(true); } }, true);
  window.addEventListener("dragenter", (e) => { if (hasFiles(e)) { dragDepth++; dropping(true); } }, true);
  window.addEventListener("dragleave", (e) => { if (hasFiles(e) && --dragDepth <= 0) { dragDepth = 0; dropping(false); } }, true);
  const findInput = () => Array.from(document.querySelectorAll("input[type=file]")).find(isStudioInput);
  window.addEventListener("drop", async (e) => {
    dragDepth = 0;
    dropping(false);
    if (!hasFiles(e) || !e.dataTransfer.files.length) return;
    e.preventDefault();
    e.stopPropagation();
    const files = Array.from(e.dataTransfer.files);
    let input = findInput();
    if (!input) {  // another tab is shown (its panel is not mounted): go to the Images tab first
      const tab = Array.from(document.querySelectorAll("[role=tab]")).find((t) => t.textContent.trim() === "Images");
      if (tab) {
        for (const type of ["pointerdown", "mousedown", "pointerup", "mouseup"]) {
          tab.dispatchEvent(new MouseEvent(type, { bubbles: true, cancelable: true, button: 0 }));
        }
        tab.click();
      }
      for (let t = 0; t < 100 && !(input = findInput()); t++) await sleep(50);
    }
    if (input) send(input, files);
  }, true);
})();
"""

# --- the page: keys where you look, clicks on the grid, messages on screen ---------------------------------------
#
# viser 1.1.1 sends no tab change, no click on an image or on HTML, and places its notifications beside a left-docked
# panel (off screen when the panel has the width). `PAGE_SHIM_JS`, beside the upload shim in the served page, leans
# on these facts of the client, pinned by `CLIENT_SOURCES_SHA256` (the client's own sources, shipped in the wheel):
#
# - tabs are Mantine tabs (`role=tab`, `aria-selected`) (components/TabGroup.tsx): the shim lets the label keys
#   (1 2 0 ← → N S M L) through only while the Label tab is shown, undo/redo on the Label and Images tabs, and takes
#   the focus off a tab once it is clicked, so ← → move images instead of switching tabs; on the Images tab 1 2 0
#   label the grid's selection ("bulk|KEY" on the channel); each change of the shown tab is told ("tab|NAMES");
# - hotkeys are Mantine's `useHotkeys` on the document (CommandPalette.tsx): a window listener in the capture phase
#   runs first and can stop a key;
# - a text box is `<label for=UUID>` beside a Mantine input whose onChange sends the value (components/common.tsx,
#   TextInput.tsx): the shim writes "SEQ|KIND|PAYLOAD" into the per-tab hidden box labelled `CHANNEL_LABEL`
#   (studio.app.server) — a click on a `[data-studio-tile]` of an HTML grid (components/Html.tsx renders it
#   as it is) becomes "pick|MODE|FILE", with MODE open, toggle (ctrl/cmd-click) or range (shift-click);
# - notifications are Mantine's, in `.mantine-Notifications-root` (App.tsx): moved to the top right of the window,
#   with their line breaks kept (a list stays a list);
# - the dock keeps a 120 px strip of scene beside the widest panel (dock/DockManager.tsx, `[data-dock-region]`):
#   while a tab's room is off (studio.app.layout.ROOM_OFF_MARK is on its page) the panel's region covers it;
# - a text area (components/TextInput.tsx, multiline) is a React-controlled `<textarea>`: the shim wraps the
#   prototype's `value` setter so a value the server sets (the merged prompt text) keeps the caret in place;
# - viser's websocket runs in a Worker (WebsocketClientWorker.ts): the shim wraps `Worker` to hear its messages, and
#   a click or bulk key with no message back within 0.3 s shows a spinner in place until one comes;
# - `?` shows the keys in an overlay (pure page, nothing sent).

#: sha256 of the viser client sources the page shim leans on (paths under viser/client/src).
CLIENT_SOURCES_SHA256 = {
    "components/TabGroup.tsx": "30bef43127759d75592fcb467894f7e137202c8a84936b38cf5b9df9fec2dcb1",
    "CommandPalette.tsx": "e0e236177c6bd4cae7e43772de5165ae451f942ac3e8ebf19c3f5f7bced39719",
    "components/common.tsx": "64d1683d2733cfe74f9c53f9c7f5659f46a91f102502a67a04bb461cdbd0725e",
    "components/TextInput.tsx": "6196caff3ff0fff9d38b75aed0d528f7b051a3c4df12c9bfe7d103b50d88cd9d",
    "components/UploadButton.tsx": "b657e8492730b3ea7f9d17bed29da29ca765fe20a8a3134e46fc65163f0048a0",
    "components/Html.tsx": "86112d0d74c4f412de7c3983575115d0160d10d61f6b16815152421fe92c7868",
    "dock/DockManager.tsx": "d73b086d92bc8615d534e6fb59d089809f1672da30d9a75bab6362f5771eabb0",
    "App.tsx": "b26ef6f012aa2bfeebf384110824852e2db45d058872f23ae5aed5825539fa65",
    "WebsocketClientWorker.ts": "791d9427e1e56e72a434d61b35c97d583382d0e5538cdd1019c9f4811cecb94e",
}
CHANNEL_LABEL = "studio-channel"
#: The push mark as it is written inside a JavaScript string.
PUSH_MARK_JS = json.dumps(PUSH_MARK)[1:-1]
#: The keys the `?` overlay lists (kept here, beside the shim that shows them).
KEYS_HELP = (
    ("1 / 2 / 0", "label positive / negative / unlabelled, then the next image (Label tab)"),
    ("1 … K / 0", "a project of K states: label state 1 … K (its order) / unlabelled, then the next image"),
    ("1 / 2 / 0 on the Images tab", "label every selected tile of the grid (K states: 1 … K / 0)"),
    ("← / →", "previous / next image (Label tab)"),
    ("N", "next unlabelled image"),
    ("L", "label next: the image the weights are least sure of"),
    ("S", "switch the split (D_opt ↔ D_eval)"),
    ("M", "mark one end of a range"),
    ("U or Ctrl/Cmd+Z", "undo this tab's last edit (label, range, delete, restore, upload, auto split)"),
    ("Ctrl/Cmd+Shift+Z", "redo"),
    ("click / shift-click / ctrl-click", "a grid tile: open it / select a run / add or remove it"),
    ("Ctrl/Cmd+K", "every command"),
    ("?", "this list (Esc closes it)"),
)

PAGE_SHIM_JS = r"""
(() => {
  const CHANNEL = "__CHANNEL__";
  const KEYS = __KEYS__;
  const DIGITS = ["0", "1", "2", "3", "4", "5", "6", "7", "8", "9"];
  const LABEL_KEYS = new Set([...DIGITS, "arrowleft", "arrowright", "n", "s", "m", "l"]);
  const UNDO_KEYS = new Set(["u", "z"]);
  const style = document.createElement("style");
  style.textContent = `
    .mantine-Notifications-root { left: auto !important; right: 1em !important;
      width: min(26em, calc(100vw - 2em)) !important; max-width: none !important; }
    html:has([data-studio-room-off]) [data-dock-region=left],
    html:has([data-studio-room-off]) [data-dock-region=left] > div > div { width: 100% !important; }
    html:has([data-studio-room-off]) [data-dock-region=left] { z-index: 5 !important; }
    .mantine-Notification-description { white-space: pre-line; }
    [data-studio-hidden] { display: none !important; }
    [data-studio-tile] { cursor: pointer; }
    #studio-keys { position: fixed; inset: 0; z-index: 10000; background: rgba(0,0,0,.35);
      display: flex; align-items: center; justify-content: center; }
    #studio-keys > div { background: #fff; border-radius: 8px; padding: 1em 1.5em; max-width: 40em;
      font: 14px system-ui, sans-serif; box-shadow: 0 4px 24px rgba(0,0,0,.3); }
    #studio-keys td { padding: .2em .8em .2em 0; vertical-align: top; }
    #studio-keys td:first-child { font-weight: 600; white-space: nowrap; }
    [data-studio-busy]::after, #studio-busy::before { content: ""; display: inline-block; width: .85em; height: .85em;
      margin: 0 .4em; border: 2px solid currentColor; border-right-color: transparent; border-radius: 50%;
      vertical-align: -.12em; animation: studio-spin .7s linear infinite; }
    #studio-busy { position: fixed; top: .6em; right: 1em; z-index: 10001; background: #fff; color: #2860dc;
      padding: .2em .7em; border-radius: 6px; font: 13px system-ui, sans-serif; box-shadow: 0 1px 6px rgba(0,0,0,.2); }
    @keyframes studio-spin { to { transform: rotate(360deg); } }`;
  document.head.appendChild(style);

  // A text area the server rewrites (the merged prompt text, studio.app.text_merge) keeps the caret where the
  // person was typing: React sets `value` through the prototype's setter, which moves the caret to the end.
  // The server's push is "TEXT<MARK>HASH", HASH naming the box's text it was made from: a box still holding that
  // text shows TEXT and sends it back (the server then knows what the box shows); a box typed in since keeps its
  // own text and sends that, so a push never overwrites a keystroke on its way to the server (issue 31).
  const PUSH_MARK = "__PUSH_MARK__";
  const fnv = (s) => {  // FNV-1a over UTF-16 code units (studio.app.text_merge.base_tag)
    let h = 0x811c9dc5;
    for (let i = 0; i < s.length; i++) { h ^= s.charCodeAt(i); h = Math.imul(h, 0x01000193) >>> 0; }
    return h.toString(16).padStart(8, "0");
  };
  const area = Object.getOwnPropertyDescriptor(HTMLTextAreaElement.prototype, "value");
  const tellServer = (el) => setTimeout(() => {  // React's onChange sends the box's text, as a keystroke does
    if (el.isConnected) el.dispatchEvent(new Event("input", { bubbles: true }));
  }, 0);
  Object.defineProperty(HTMLTextAreaElement.prototype, "value", {
    configurable: true,
    enumerable: area.enumerable,
    get() { return area.get.call(this); },
    set(v) {
      const old = area.get.call(this);
      let next = String(v);
      const mark = next.indexOf(PUSH_MARK);
      if (mark >= 0) {
        const base = next.slice(mark + PUSH_MARK.length);
        next = next.slice(0, mark);
        tellServer(this);
        window.__studioPushes = (window.__studioPushes || 0) + 1;
        if (fnv(old) !== base) { window.__studioPushesKept = (window.__studioPushesKept || 0) + 1; return; }
      }
      if (this !== document.activeElement || old === next) { area.set.call(this, next); return; }
      let pre = 0;
      while (pre < old.length && pre < next.length && old[pre] === next[pre]) pre++;
      let suf = 0;
      while (suf < old.length - pre && suf < next.length - pre &&
             old[old.length - 1 - suf] === next[next.length - 1 - suf]) suf++;
      // a caret inside the changed span goes to its nearer end (the span may join two edits far apart)
      const end = old.length - suf;
      const move = (c) => c <= pre ? c : c >= end ? c + next.length - old.length
        : c - pre <= end - c ? pre : next.length - suf;
      const [s, e] = [move(this.selectionStart), move(this.selectionEnd)];
      area.set.call(this, next);
      this.setSelectionRange(s, e);
    },
  });

  // Work that shows itself: a click (button, tab, tile) or a key sent to the server that has no answer after
  // __studioBusyAfterMs shows a spinner in place (on the clicked element; for keys, in the window's corner) until
  // the next message from the server (viser's websocket lives in a Worker: its messages are heard here).
  window.__studioBusyAfterMs = 300;
  let waiting = null;
  const busyMark = document.createElement("div");
  busyMark.id = "studio-busy";
  busyMark.textContent = "working…";
  const settle = () => {
    if (!waiting) return;
    clearTimeout(waiting.timer);
    if (waiting.el) waiting.el.removeAttribute("data-studio-busy");
    busyMark.remove();
    waiting = null;
  };
  const busy = (el) => {
    settle();
    const shown = performance.now();
    waiting = { el, shown, timer: setTimeout(() => {
      if (!waiting) return;
      if (el && el.isConnected) el.setAttribute("data-studio-busy", "");
      else document.body.appendChild(busyMark);
      window.__studioBusyShown = (window.__studioBusyShown || 0) + 1;
      waiting.timer = setTimeout(settle, 15000);  // no answer at all: not shown forever
    }, window.__studioBusyAfterMs) };
  };
  const RealWorker = window.Worker;
  if (RealWorker) {
    window.Worker = class extends RealWorker {
      constructor(...args) {
        super(...args);
        this.addEventListener("message", () => { if (waiting && performance.now() - waiting.shown > 20) settle(); });
      }
    };
  }
  document.addEventListener("click", (e) => {
    const el = e.target instanceof Element ? e.target.closest("button, [role=tab], [data-studio-tile]") : null;
    if (el && !el.closest("#studio-keys")) busy(el);
  }, true);
  window.__studioBusy = busy;

  // The per-tab channel to the server: a hidden text box.
  const setValue = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set;
  let seq = 0;
  const channel = () => {
    for (const label of document.querySelectorAll("label")) {
      if (label.textContent.trim() !== CHANNEL) continue;
      let row = label;
      while (row && !row.querySelector("input")) row = row.parentElement;
      if (!row) return null;
      (row.parentElement || row).setAttribute("data-studio-hidden", "");
      return row.querySelector("input");
    }
    return null;
  };
  new MutationObserver(() => channel()).observe(document.documentElement, { childList: true, subtree: true });
  const send = (kind, payload) => {
    const input = channel();
    if (!input) return false;
    setValue.call(input, `${++seq}|${kind}|${payload}`);
    input.dispatchEvent(new Event("input", { bubbles: true }));
    window.__studioSent = (window.__studioSent || 0) + 1;
    if (kind === "bulk" && window.__studioBusy) window.__studioBusy(null);
    return true;
  };
  window.__studioSend = send;

  const shownTabs = () =>
    Array.from(document.querySelectorAll("[role=tab][aria-selected=true]")).map((t) => t.textContent.trim());
  // The shown tab, told to the server whenever it changes (the room is drawn beside the Robot tab only).
  let toldTabs = "";
  const tellTabs = () => {
    const now = shownTabs().join(",");
    if (now && now !== toldTabs && send("tab", now)) toldTabs = now;
  };
  // Tabs not needed yet (a project with no image: studio.app.first_steps.hidden_tabs), named by the server in a
  // [data-studio-hide-tabs] marker; the shown tab is never hidden.
  const hideTabs = () => {
    const marker = document.querySelector("[data-studio-hide-tabs]");
    const names = marker ? marker.getAttribute("data-studio-hide-tabs").split(",") : [];
    for (const tab of document.querySelectorAll("[role=tab]")) {
      const hide = names.includes(tab.textContent.trim()) && tab.getAttribute("aria-selected") !== "true";
      if (hide !== tab.hasAttribute("data-studio-hidden")) {
        if (hide) tab.setAttribute("data-studio-hidden", ""); else tab.removeAttribute("data-studio-hidden");
      }
    }
  };
  new MutationObserver(hideTabs).observe(document.documentElement,
    { childList: true, subtree: true, characterData: true, attributes: true,
      attributeFilter: ["aria-selected", "data-studio-hide-tabs"] });
  new MutationObserver(tellTabs).observe(document.documentElement,
    { childList: true, subtree: true, attributes: true, attributeFilter: ["aria-selected"] });
  const showTab = (name) => {
    const tab = Array.from(document.querySelectorAll("[role=tab]")).find((t) => t.textContent.trim() === name);
    if (!tab) return;
    for (const type of ["pointerdown", "mousedown", "pointerup", "mouseup"]) {
      tab.dispatchEvent(new MouseEvent(type, { bubbles: true, cancelable: true, button: 0 }));
    }
    tab.click();
    setTimeout(() => tab.blur(), 0);
  };
  window.__studioShowTab = showTab;

  // The keys overlay.
  const overlay = () => document.getElementById("studio-keys");
  const toggleKeys = () => {
    if (overlay()) { overlay().remove(); return; }
    const wrap = document.createElement("div");
    wrap.id = "studio-keys";
    const box = document.createElement("div");
    const title = document.createElement("h3");
    title.textContent = "Keys";
    const table = document.createElement("table");
    for (const [key, what] of KEYS) {
      const row = table.insertRow();
      row.insertCell().textContent = key;
      row.insertCell().textContent = what;
    }
    box.append(title, table);
    wrap.appendChild(box);
    wrap.addEventListener("click", () => wrap.remove());
    document.body.appendChild(wrap);
  };

  window.addEventListener("keydown", (e) => {
    const t = e.target;
    if (t instanceof HTMLElement && (t.isContentEditable || ["INPUT", "TEXTAREA", "SELECT"].includes(t.tagName))) return;
    const key = (e.key || "").toLowerCase();
    if (key === "?") { e.preventDefault(); e.stopImmediatePropagation(); toggleKeys(); return; }
    if (key === "escape" && overlay()) { overlay().remove(); return; }
    const tabs = shownTabs();
    if (DIGITS.includes(key) && !e.ctrlKey && !e.metaKey && !e.altKey && tabs.includes("Images")) {
      e.stopImmediatePropagation();  // on the Images tab a label key labels the grid's selection
      send("bulk", key);
      return;
    }
    const held = (LABEL_KEYS.has(key) && !tabs.includes("Label")) ||
      (UNDO_KEYS.has(key) && !tabs.includes("Label") && !tabs.includes("Images"));
    if (held) {
      e.stopImmediatePropagation();  // not on the tab it belongs to: the key does nothing
      window.__studioKeysHeld = (window.__studioKeysHeld || 0) + 1;
    }
    else if (LABEL_KEYS.has(key) && !e.ctrlKey && !e.metaKey) busy(null);  // the cursor's move: shown if slow
  }, true);

  document.addEventListener("click", (e) => {
    const el = e.target instanceof Element ? e.target : null;
    const tab = el && el.closest("[role=tab]");
    if (tab) { setTimeout(() => { if (document.activeElement === tab) tab.blur(); }, 0); return; }
    const tile = el && el.closest("[data-studio-tile]");
    if (!tile) return;
    e.preventDefault();
    const mode = e.shiftKey ? "range" : (e.ctrlKey || e.metaKey) ? "toggle" : "open";
    if (send("pick", `${mode}|${tile.getAttribute("data-studio-tile")}`) && mode === "open") showTab("Label");
  }, true);
  // a shift-click selects tiles, not the page's text
  document.addEventListener("mousedown", (e) => {
    if (e.shiftKey && e.target instanceof Element && e.target.closest("[data-studio-tile]")) e.preventDefault();
  }, true);
})();
"""


def page_shim_js() -> str:
    """The page shim with its constants filled in."""
    return (
        PAGE_SHIM_JS.replace("__CHANNEL__", CHANNEL_LABEL)
        .replace("__KEYS__", json.dumps(KEYS_HELP))
        .replace("__PUSH_MARK__", PUSH_MARK_JS)
    )


def client_source_digests() -> dict[str, str | None]:
    """sha256 of each client source the page shim leans on (None: not in the installed viser)."""
    root = Path(viser.__file__).parent / "client" / "src"
    out: dict[str, str | None] = {}
    for rel in CLIENT_SOURCES_SHA256:
        path = root / rel
        out[rel] = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None
    return out
