"""The live view in a real headless Chromium (Debian's), driven over the DevTools protocol: the page
loads without a console error (its CSP forbids anything external), a projection appears once the rig
produces a volume and a newer one replaces it, start and stop work, and a screenshot is kept under
the build directory (test-artifacts/live-view.png)."""
import os
import time

import pytest

import slfm_http_support as hs
from cdp import Browser

CHROMIUM = "/usr/bin/chromium"


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    s = hs.target_server(tmp_path_factory.mktemp("web"))
    yield s
    s.stop()


@pytest.fixture(scope="module")
def browser():
    assert os.path.exists(CHROMIUM), "chromium is in tools/apt-packages.txt; install it"
    b = Browser(CHROMIUM)
    yield b
    b.close()


def artifact_dir():
    d = os.environ.get("SLFM_ARTIFACT_DIR") or os.path.join(os.getcwd(), "test-artifacts")
    os.makedirs(d, exist_ok=True)
    return d


def test_live_view(srv, browser):
    client = srv.client()
    if client.status()["state"] not in ("idle", "error"):
        client.stop()
        client.wait_state(("idle", "error"))
    browser.call("Page.navigate", url=f"{srv.url}/#token={srv.token}")
    browser.wait_for("document.readyState === 'complete' && window.slfmView !== undefined", what="page load")
    browser.wait_for("window.slfmView.streamOpen", what="event stream")
    browser.wait_for("document.getElementById('state').textContent === 'idle'", what="idle state shown")
    # The token moved from the fragment into the tab's storage; it never went to the server in a URL.
    assert browser.evaluate("location.hash") == ""
    assert browser.evaluate("document.getElementById('token').value") == srv.token

    browser.evaluate("document.getElementById('mode').value = 'both'")
    before = client.status()["last_volume_id"]
    browser.click("#start")
    browser.wait_for("document.getElementById('state').textContent === 'acquiring'", what="acquiring shown")
    assert client.status()["state"] == "acquiring" and client.status()["mode"] == "both"

    first = browser.wait_for(f"window.slfmView.shownVolumeId > {before} && window.slfmView.shownVolumeId",
                             what="a projection of a new volume")
    newer = browser.wait_for(f"window.slfmView.shownVolumeId > {first} && window.slfmView.shownVolumeId",
                             what="a newer projection")
    assert newer > first
    # The three projections are real images of the volume: its shape and visible structure.
    entry = next(v for v in client.volumes(since=newer - 1, limit=1))
    nz, ny, nx = entry["shape"]
    # (A newer volume may be swapping in meanwhile: read the images once each is complete.)
    sizes = browser.wait_for("(() => { const s = ['xy','xz','yz'].map(a => document.getElementById('mip-' + a));"
                             " return s.every(i => i.complete && i.naturalWidth) ?"
                             " s.map(i => [i.naturalWidth, i.naturalHeight]) : null; })()", what="complete images")
    assert sizes == [[nx, ny], [nx, nz], [ny, nz]], sizes
    contrast = browser.wait_for(
        "(() => { const i = document.getElementById('mip-xy'); if (!i.complete || !i.naturalWidth) return null;"
        " const c = document.createElement('canvas');"
        " c.width = i.naturalWidth; c.height = i.naturalHeight; const g = c.getContext('2d'); g.drawImage(i, 0, 0);"
        " const d = g.getImageData(0, 0, c.width, c.height).data; let lo = 255, hi = 0;"
        " for (let k = 0; k < d.length; k += 4) { lo = Math.min(lo, d[k]); hi = Math.max(hi, d[k]); }"
        " return [lo, hi]; })()")
    assert contrast[0] < 30 and contrast[1] > 220, contrast
    # Per-mode latency rows and the ring gauge are filled in.
    browser.wait_for("document.querySelectorAll('#latency tr.mode-row').length >= 2", what="per-mode latency")
    rows = browser.evaluate("[...document.querySelectorAll('#latency tr.mode-row')].map(r => r.cells[0].textContent)")
    assert any("serenet" in r for r in rows) and any("rl" in r for r in rows), rows
    assert browser.evaluate("document.getElementById('ring-text').textContent").count("/") == 1
    # The speed/accuracy table (GET /modes): one row per mode the server lists.
    listed = [m["name"] for m in srv.get("/api/v1/modes").json()["modes"]]
    browser.wait_for(f"document.querySelectorAll('#modes-table tr.trade-row').length === {len(listed)}", what="modes table")
    assert browser.evaluate("[...document.querySelectorAll('#modes-table tr.trade-row')].map(r => r.cells[0].textContent)") == listed
    time.sleep(0.3)
    browser.screenshot(os.path.join(artifact_dir(), "live-view.png"))

    browser.click("#stop")
    browser.wait_for("document.getElementById('state').textContent === 'idle'", what="idle after stop")
    assert client.status()["state"] == "idle"
    assert browser.console_errors() == []


def test_start_without_token_is_refused_in_the_page(srv, browser):
    client = srv.client()
    if client.status()["state"] not in ("idle", "error"):
        client.stop()
        client.wait_state(("idle", "error"))
    browser.evaluate("sessionStorage.clear()")
    browser.call("Page.navigate", url=f"{srv.url}/")
    browser.wait_for("document.readyState === 'complete' && window.slfmView && window.slfmView.streamOpen",
                     what="page load")
    browser.wait_for("document.getElementById('state').textContent === 'idle'", what="idle")
    browser.evaluate("document.getElementById('token').value = ''")
    browser.click("#start")
    msg = browser.wait_for("document.getElementById('message').textContent", what="a refusal message")
    assert "token" in msg.lower()
    assert srv.client().status()["state"] == "idle"
