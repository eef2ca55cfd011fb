"""Load a page in a real headless browser (Debian's chromium) and report what went wrong.

Talks the Chrome DevTools Protocol over ``--remote-debugging-pipe`` (file descriptors 3 and
4, messages as JSON ended by a NUL byte): no library, no port, nothing downloaded. Used by
the report tests; ``python tests/browser.py FILE.html`` prints the findings of one page.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"


def chromium() -> str | None:
    """The browser's path, or None when it is not installed."""
    path = CHROMIUM if os.access(CHROMIUM, os.X_OK) else shutil.which("chromium")
    return path


@dataclass
class PageCheck:
    """What a page did while it loaded."""

    loaded: bool = False
    failed_requests: list[str] = field(default_factory=list)
    exceptions: list[str] = field(default_factory=list)
    console_errors: list[str] = field(default_factory=list)
    images: int = 0
    broken_images: int = 0
    tables: int = 0
    external: list[str] = field(default_factory=list)

    @property
    def problems(self) -> list[str]:
        """Everything that is wrong, one string each (empty: the page is fine)."""
        out = [f"request failed: {r}" for r in self.failed_requests]
        out += [f"script error: {e}" for e in self.exceptions]
        out += [f"console error: {e}" for e in self.console_errors]
        out += [f"external resource: {u}" for u in self.external]
        if self.broken_images:
            out.append(f"{self.broken_images} of {self.images} images did not load")
        if not self.loaded:
            out.append("the load event never fired")
        return out


class _Pipe:
    def __init__(self, proc: subprocess.Popen, to_browser: int, from_browser: int) -> None:
        self.proc, self.w, self.r = proc, to_browser, from_browser
        self.buf = b""
        self.next_id = 0
        self.events: list[dict] = []

    def send(self, method: str, params: dict | None = None, session: str | None = None) -> int:
        self.next_id += 1
        msg = {"id": self.next_id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self.w, json.dumps(msg).encode() + b"\0")
        return self.next_id

    def read(self, timeout_s: float) -> dict | None:
        import select

        deadline = time.monotonic() + timeout_s
        while b"\0" not in self.buf:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self.r], [], [], left)[0]:
                return None
            chunk = os.read(self.r, 1 << 16)
            if not chunk:
                return None
            self.buf += chunk
        msg, self.buf = self.buf.split(b"\0", 1)
        return json.loads(msg)

    def call(self, method: str, params: dict | None = None, session: str | None = None, timeout_s: float = 20.0) -> dict:
        i = self.send(method, params, session)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.read(deadline - time.monotonic())
            if m is None:
                break
            if m.get("id") == i:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m.get("result", {})
            self.events.append(m)
        raise TimeoutError(f"{method}: no answer from the browser")


def check_page(path: str | os.PathLike[str], timeout_s: float = 30.0) -> PageCheck:
    """Open ``path`` (a local HTML file) in headless chromium; return what failed while it loaded.

    Raises
    ------
    FileNotFoundError
        No chromium on this machine.
    """
    exe = chromium()
    if exe is None:
        raise FileNotFoundError(CHROMIUM)
    url = Path(path).resolve().as_uri()
    to_r, to_w = os.pipe()  # browser reads fd 3
    from_r, from_w = os.pipe()  # browser writes fd 4
    profile = tempfile.mkdtemp(prefix="chromium-profile-")

    def fds() -> None:  # in the child: its two ends as fds 3 and 4, inheritable (the pipes are O_CLOEXEC)
        a, b = os.dup(to_r), os.dup(from_w)  # above 4, so the dup2s below cannot clobber each other
        os.dup2(a, 3)
        os.dup2(b, 4)

    args = [exe, "--headless=new", "--remote-debugging-pipe", "--no-sandbox", "--disable-gpu", "--no-first-run",
            "--no-default-browser-check", "--disable-extensions", "--disable-background-networking",
            f"--user-data-dir={profile}", "about:blank"]  # fmt: skip
    # the browser's ends go to fds 3 and 4 after the fork; close_fds would close them again
    proc = subprocess.Popen(args, preexec_fn=fds, close_fds=False, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)  # noqa: PLW1509 - fds only, no locks  # fmt: skip
    os.close(to_r)
    os.close(from_w)
    pipe = _Pipe(proc, to_w, from_r)
    result = PageCheck()
    try:
        target = pipe.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = pipe.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Page", "Runtime", "Network", "Log"):
            pipe.call(f"{domain}.enable", session=session)
        pipe.call("Page.navigate", {"url": url}, session=session)
        deadline = time.monotonic() + timeout_s
        requested: dict[str, str] = {}
        while time.monotonic() < deadline and not result.loaded:
            m = pipe.events.pop(0) if pipe.events else pipe.read(deadline - time.monotonic())
            if m is None:
                break
            method, p = m.get("method", ""), m.get("params", {})
            if method == "Page.loadEventFired":
                result.loaded = True
            elif method == "Network.requestWillBeSent":
                u = p.get("request", {}).get("url", "")
                requested[p.get("requestId", "")] = u
                if not (u.startswith("data:") or u.startswith("file:") or u == "about:blank"):
                    result.external.append(u)
            elif method == "Network.loadingFailed":
                result.failed_requests.append(f"{requested.get(p.get('requestId'), '?')}: {p.get('errorText')}")
            elif method == "Network.responseReceived" and p.get("response", {}).get("status", 200) >= 400:
                result.failed_requests.append(f"{p['response'].get('url')}: HTTP {p['response'].get('status')}")
            elif method == "Runtime.exceptionThrown":
                d = p.get("exceptionDetails", {})
                result.exceptions.append(d.get("exception", {}).get("description") or d.get("text", "?"))
            elif method == "Runtime.consoleAPICalled" and p.get("type") == "error":
                result.console_errors.append(" ".join(str(a.get("value", a.get("description", ""))) for a in p.get("args", [])))
            elif method == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                result.console_errors.append(p["entry"].get("text", "?"))
        # images decoded, tables present (what the DOM holds after load)
        expr = ("JSON.stringify({n: document.images.length, broken: Array.from(document.images)"
                ".filter(i => !(i.complete && i.naturalWidth > 0)).length, tables: document.querySelectorAll('table').length})")
        r = pipe.call("Runtime.evaluate", {"expression": expr, "returnByValue": True}, session=session)
        dom = json.loads(r["result"]["value"])
        result.images, result.broken_images, result.tables = dom["n"], dom["broken"], dom["tables"]
        # late events (an error just after load)
        while (m := pipe.read(0.3)) is not None:
            if m.get("method") == "Runtime.exceptionThrown":
                result.exceptions.append(m["params"].get("exceptionDetails", {}).get("text", "?"))
            elif m.get("method") == "Network.loadingFailed":
                result.failed_requests.append(m["params"].get("errorText", "?"))
        try:
            pipe.call("Browser.close", timeout_s=5.0)
        except (TimeoutError, RuntimeError, OSError):
            pass
    finally:
        os.close(to_w)
        os.close(from_r)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        shutil.rmtree(profile, ignore_errors=True)
    return result


if __name__ == "__main__":  # pragma: no cover - a developer's aid
    for f in sys.argv[1:]:
        c = check_page(f)
        print(f, f"images {c.images}, tables {c.tables}", c.problems or "ok")
