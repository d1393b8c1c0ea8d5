"""A real headless browser for tests (not a test module): Debian's Chromium driven over the Chrome
DevTools protocol on a pipe (``--remote-debugging-pipe``: no extra package, no port).

``open_page(path, ready_js, result_js)`` loads a local HTML file with the network cut off (a dead
proxy: a page that fetches anything logs an error), waits until the JavaScript expression
``ready_js`` is true, and returns ``(value of result_js, errors)``: every uncaught exception,
``console.error`` / ``console.assert`` call and browser log entry of level error, as text.
"""

from __future__ import annotations

import json
import os
import queue
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path

CHROMIUM = next(
    (shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None
)
SKIP_REASON = "no Chromium on PATH (apt-get install chromium); the HTML report is not opened in a browser"


class _Pipe:
    def __init__(self, proc, write_fd: int, read_fd: int):
        self.proc, self.write_fd, self.events = proc, write_fd, queue.Queue()
        self.next_id = 0
        threading.Thread(target=self._read, args=(read_fd,), daemon=True).start()

    def _read(self, fd: int) -> None:
        buf = b""
        while chunk := os.read(fd, 1 << 16):
            buf += chunk
            *messages, buf = buf.split(b"\0")
            for m in messages:
                self.events.put(json.loads(m))
        self.events.put(None)

    def send(self, method: str, params=None, session: str | None = None) -> int:
        self.next_id += 1
        msg = {"id": self.next_id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self.write_fd, json.dumps(msg).encode() + b"\0")
        return self.next_id

    def wait(self, until, deadline: float, seen: list):
        """Read messages (all kept in ``seen``) until ``until(msg)`` is true; -> that message (one
        already read, e.g. a load event that came before the navigation's answer, counts too)."""
        for msg in seen:
            if until(msg):
                return msg
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("the browser did not answer in time")
            msg = self.events.get(timeout=left)
            if msg is None:
                raise RuntimeError("the browser closed its DevTools pipe")
            seen.append(msg)
            if until(msg):
                return msg

    def call(self, method: str, params=None, session=None, deadline=None, seen=None) -> dict:
        i = self.send(method, params, session)
        msg = self.wait(lambda m: m.get("id") == i, deadline, seen)
        if "error" in msg:
            raise RuntimeError(f"{method}: {msg['error']}")
        return msg["result"]


def _errors(messages: list) -> list[str]:
    out = []
    for m in messages:
        p = m.get("params", {})
        if m.get("method") == "Runtime.exceptionThrown":
            d = p["exceptionDetails"]
            out.append(f"uncaught: {d.get('exception', {}).get('description') or d.get('text')}")
        elif m.get("method") == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
            out.append("console." + p["type"] + ": " + " ".join(str(a.get("value", a)) for a in p["args"]))
        elif m.get("method") == "Log.entryAdded" and p["entry"]["level"] == "error":
            out.append(f"log: {p['entry']['text']} ({p['entry'].get('url', '')})")
    return out


def open_page(path: str | Path, ready_js: str, result_js: str, timeout_s: float = 120.0):
    """-> (the JSON value of ``result_js`` once ``ready_js`` holds, the page's errors)."""
    deadline = time.monotonic() + timeout_s
    profile = tempfile.mkdtemp(prefix="pinchbot-chromium-")
    to_browser, from_browser = os.pipe(), os.pipe()

    def fds():  # the browser reads commands on fd 3 and writes on fd 4
        os.dup2(to_browser[0], 100)  # via high numbers: the pipe's own fds may be 3 or 4
        os.dup2(from_browser[1], 101)
        os.dup2(100, 3)
        os.dup2(101, 4)

    cmd = [
        CHROMIUM,
        "--headless",
        "--no-sandbox",
        "--remote-debugging-pipe",
        f"--user-data-dir={profile}",
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",  # software WebGL for plotly's 3D scenes
        "--proxy-server=127.0.0.1:9",  # no network: a page that needs one fails loudly
        "--no-first-run",
        "--disable-extensions",
        "--window-size=1280,900",
        "--disable-background-timer-throttling",
        "--disable-renderer-backgrounding",
        "--disable-backgrounding-occluded-windows",
        "about:blank",
    ]
    log = open(os.path.join(profile, "stderr.txt"), "wb")  # noqa: SIM115 (closed below)
    proc = subprocess.Popen(
        cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=log, close_fds=False, preexec_fn=fds
    )
    os.close(to_browser[0])
    os.close(from_browser[1])
    pipe, seen = _Pipe(proc, to_browser[1], from_browser[0]), []
    try:
        target = pipe.call("Target.createTarget", {"url": "about:blank"}, deadline=deadline, seen=seen)
        session = pipe.call(
            "Target.attachToTarget",
            {"targetId": target["targetId"], "flatten": True},
            deadline=deadline,
            seen=seen,
        )["sessionId"]
        for method in ("Runtime.enable", "Log.enable", "Page.enable"):
            pipe.call(method, session=session, deadline=deadline, seen=seen)
        pipe.call("Page.navigate", {"url": Path(path).resolve().as_uri()}, session, deadline, seen)
        pipe.wait(lambda m: m.get("method") == "Page.loadEventFired", deadline, seen)

        def evaluate(expression: str):
            params = {"expression": expression, "returnByValue": True}
            return pipe.call("Runtime.evaluate", params, session, deadline, seen)["result"].get("value")

        while not evaluate(f"!!({ready_js})"):
            time.sleep(0.25)
        value = evaluate(f"JSON.stringify({result_js})")
        return json.loads(value), _errors(seen)
    finally:
        try:
            pipe.send("Browser.close")
            proc.wait(timeout=10)
        except Exception:
            proc.kill()
            proc.wait()
        log.close()
        os.close(to_browser[1])
        shutil.rmtree(profile, ignore_errors=True)
