"""The documentation site: it builds with no warning, and its pages open in a real browser without a fault.

The site is built once (``python -m sphinx -W --keep-going``, every cross-reference checked) into
``docs/_build/html``; headless Chromium then opens the front page, an environment page, the results
and an API page over the DevTools protocol and fails on a JavaScript error, a console error (a
resource that did not load), an image that did not load or an internal link to a missing page. A
screenshot of the front page is left beside the build (``docs/_build/front_page.png``).
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest

REPO = Path(__file__).resolve().parents[1]
BUILD = REPO / "docs" / "_build"
PAGES = ["index.html", "environments.html", "results.html", "api/surveillance_env.env.html"]


@pytest.fixture(scope="module")
def site() -> Path:
    pytest.importorskip("sphinx", reason='the docs extra is not installed: pip install -e ".[docs]"')
    pytest.importorskip("furo", reason='the docs extra is not installed: pip install -e ".[docs]"')
    out = BUILD / "html"
    if out.exists():
        shutil.rmtree(out)
    started = time.monotonic()
    build = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", "docs", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        timeout=900,
    )
    assert build.returncode == 0, build.stderr[-5000:]
    print(f"site built in {time.monotonic() - started:.0f} s")
    return out


def test_the_site_builds_with_no_warning_and_every_public_name_has_an_entry(site):
    inventory = (site / "objects.inv").read_bytes()
    assert inventory.startswith(b"# Sphinx inventory version 2")
    import importlib
    import zlib

    body = zlib.decompress(inventory.split(b"\n", 4)[4]).decode()
    documented = {line.split(" ", 1)[0] for line in body.splitlines()}
    for package in ("surveillance_env", "algorithms"):
        module = importlib.import_module(package)
        for name in module.__all__:
            obj = getattr(module, name)
            if callable(obj):  # classes and functions, where they are defined
                where = f"{obj.__module__}.{obj.__qualname__}"
                assert where in documented, f"{package}.{name} ({where}) has no API entry"
    assert {"experiments.storage.RunLock", "experiments.runs.TrainedRun", "experiments.evidence.compare"} <= documented


class Browser:
    """Headless Chromium over the DevTools protocol (``websocket-client``), one page at a time."""

    def __init__(self, executable: str, profile: Path) -> None:
        import websocket

        self.proc = subprocess.Popen(
            [executable, "--headless=new", "--no-sandbox", "--disable-gpu", "--remote-debugging-port=0",
             f"--user-data-dir={profile}", "--window-size=1280,900", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        port = None
        deadline = time.time() + 60
        while port is None and time.time() < deadline:
            line = self.proc.stderr.readline()
            if "DevTools listening on ws://" in line:
                port = urlparse(line.split("listening on ", 1)[1].strip()).port
        assert port, "Chromium did not start its DevTools server"
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list") as r:
            page = next(t for t in json.load(r) if t["type"] == "page")
        self.ws = websocket.create_connection(page["webSocketDebuggerUrl"], timeout=60)
        self.next_id, self.events = 0, []
        for method in ("Page.enable", "Runtime.enable", "Log.enable"):
            self.call(method)

    def call(self, method: str, **params):
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            message = json.loads(self.ws.recv())
            if message.get("id") == self.next_id:
                assert "error" not in message, message
                return message.get("result", {})
            self.events.append(message)

    def open(self, url: str) -> list[str]:
        """Load ``url``; returns the errors it raised (JavaScript exceptions, console and log errors)."""
        self.events = []
        self.call("Page.navigate", url=url)
        deadline = time.time() + 60
        while not any(e.get("method") == "Page.loadEventFired" for e in self.events) and time.time() < deadline:
            self.events.append(json.loads(self.ws.recv()))
        time.sleep(0.5)
        self.call("Runtime.evaluate", expression="1")  # collects what arrived meanwhile
        errors = []
        for e in self.events:
            params = e.get("params", {})
            if e.get("method") == "Runtime.exceptionThrown":
                errors.append(params["exceptionDetails"].get("text", "exception"))
            elif e.get("method") == "Runtime.consoleAPICalled" and params.get("type") == "error":
                errors.append(" ".join(str(a.get("value", a.get("description", ""))) for a in params["args"]))
            elif e.get("method") == "Log.entryAdded" and params["entry"]["level"] == "error":
                errors.append(f"{params['entry']['text']} {params['entry'].get('url', '')}")
        return errors

    def evaluate(self, expression: str):
        return self.call("Runtime.evaluate", expression=expression, returnByValue=True)["result"]["value"]

    def close(self) -> None:
        self.ws.close()
        self.proc.terminate()
        self.proc.wait(timeout=30)


def test_the_pages_open_in_a_browser_with_no_error_broken_image_or_broken_link(site, tmp_path):
    executable = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if executable is None:
        pytest.skip("no Chromium on this machine (Debian: apt-get install chromium); CI installs it")
    pytest.importorskip("websocket", reason='the docs extra is not installed: pip install -e ".[docs]"')
    browser = Browser(executable, tmp_path / "profile")
    try:
        for page in PAGES:
            errors = browser.open((site / page).as_uri())
            assert not errors, f"{page}: {errors}"
            assert browser.evaluate("document.title"), page
            broken = browser.evaluate(
                "Array.from(document.images).filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.src)"
            )
            assert not broken, f"{page}: images that did not load: {broken}"
            images = browser.evaluate("document.images.length")
            if page in ("index.html", "environments.html", "results.html"):
                assert images > 0, f"{page} shows no picture"
            links = browser.evaluate("Array.from(document.querySelectorAll('a[href]')).map(a => a.href)")
            for link in links:
                url = urlparse(link)
                if url.scheme == "file":
                    target = Path(unquote(url.path))
                    assert target.exists(), f"{page}: a link to {target} that does not exist"
                    if url.fragment and target.suffix == ".html":
                        html = target.read_text()
                        assert f'id="{url.fragment}"' in html, f"{page}: a link to a missing anchor {link}"
        browser.open((site / "index.html").as_uri())
        shot = browser.call("Page.captureScreenshot", format="png")
        (BUILD / "front_page.png").write_bytes(base64.b64decode(shot["data"]))
    finally:
        browser.close()
    assert (BUILD / "front_page.png").stat().st_size > 10_000
