"""The HTTP API against a running server (slfm serve-mock by default; SLFM_HTTP_TARGET for slfmd):
status, config errors, acquisition -> volumes that match the simulated ground truth, events, auth,
hostile requests answered with the right 4xx JSON error while the rig keeps acquiring."""
import io
import json
import os
import socket
import stat
import subprocess
import threading
import time

import numpy as np
import pytest
import tifffile
from PIL import Image

import slfm_http_support as hs
from slfm_http_support import SEEN, start_mock

# Waits for the rig: a real slfmd prepares its stages (PSFs, models) on first use and reconstructs for
# real, more slowly still in the sanitizer build; the mock answers at once.
SLOW = 1 if hs.EXTERNAL is None else (12 if os.environ.get("SLFM_SANITIZED") else 4)
needs_mock = pytest.mark.skipif(hs.EXTERNAL is not None, reason="needs the mock's controls")


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    s = hs.target_server(tmp_path_factory.mktemp("srv"))
    yield s
    s.stop()


@pytest.fixture(scope="module")
def client(srv):
    return srv.client()


def ensure_idle(client):
    s = client.status()
    if s["state"] in ("starting", "acquiring"):
        client.stop()
    return client.wait_state(("idle", "error"), timeout=10 * SLOW)


def test_status(srv):
    r = srv.get("/api/v1/status")
    assert r.status == 200
    s = r.json()
    assert s["state"] in ("idle", "error")
    assert s["version"] and s["optics_preset"]
    assert r.headers["x-content-type-options"] == "nosniff"
    assert r.headers["cache-control"] == "no-store"


def test_head_is_get_without_body(srv):
    r = srv.request("HEAD", "/api/v1/status")
    assert r.status == 200 and r.body == b""


def test_token_file_is_private(srv):
    if not srv.is_mock:
        pytest.skip("the token file belongs to the external daemon")
    st = os.stat(os.path.join(srv.state_dir, "token"))
    assert stat.S_IMODE(st.st_mode) == 0o600
    assert len(srv.token) == 64 and int(srv.token, 16) >= 0


def test_actions_need_the_token(srv):
    for method, path in (("PUT", "/api/v1/config"), ("POST", "/api/v1/acquisition/start"),
                         ("POST", "/api/v1/acquisition/stop"), ("POST", "/api/v1/reconstruct")):
        r = srv.request(method, path, body={})
        assert r.status == 401 and r.code == "missing_token", (method, path, r.body)
        assert r.headers["www-authenticate"].startswith("Bearer")
        r = srv.request(method, path, body={}, token="0" * 64)
        assert r.status == 403 and r.code == "invalid_token", (method, path)
        r = srv.request(method, path, body={}, headers={"Authorization": "Basic dXNlcjpwYXNz"})
        assert r.status == 401
    # Reads need none on loopback.
    assert srv.get("/api/v1/config").status == 200


def test_config_errors_name_the_field(srv):
    before = srv.get("/api/v1/config").json()
    if not srv.is_mock:
        r = srv.request("PUT", "/api/v1/config", body={"no_such_section": {}}, token=True)
        assert r.status == 422 and r.json()["error"]["field"]
        return
    cases = [
        ({"acquisition": {"bogus": 1}}, "acquisition.bogus"),
        ({"acquisition": {"rate_hz": "fast"}}, "acquisition.rate_hz"),
        ({"acquisition": {"rate_hz": 1e6}}, "acquisition.rate_hz"),
        ({"volume": {"nz": 0}}, "volume.nz"),
        ({"optics": {"preset": "99x-9"}}, "optics.preset"),
        ({"volume": 3}, "volume"),
        ({"acquisition": {"rate_hz": 20}, "recorder": {"enabled": "yes"}}, "recorder.enabled"),
    ]
    for patch, field in cases:
        r = srv.request("PUT", "/api/v1/config", body=patch, token=True)
        assert r.status == 422, (patch, r.body)
        e = r.json()["error"]
        assert e["code"] == "invalid_config" and e["field"] == field, (patch, e)
        assert field in e["message"]
    # Atomic: the valid part of a rejected patch (rate_hz 20) was not applied.
    assert srv.get("/api/v1/config").json() == before
    r = srv.request("PUT", "/api/v1/config", body={"acquisition": {"rate_hz": 12.5}}, token=True)
    assert r.status == 200 and r.json()["acquisition"]["rate_hz"] == 12.5
    r = srv.request("PUT", "/api/v1/config", body={"acquisition": {"rate_hz": before["acquisition"]["rate_hz"]}},
                    token=True)
    assert r.json() == before


@pytest.mark.parametrize("body,code", [
    (b"{", "malformed_json"),
    (b"{\"a\": 1,}", "malformed_json"),
    (b"[1, 2]", "expected_object"),
    (b"{\"a\": 1, \"a\": 2}", "malformed_json"),
    (b"{\"a\":" + b"[" * 40 + b"]" * 40 + b"}", "json_too_deep"),
    (b"\xff\xfe{}", "malformed_json"),
])
def test_malformed_json(srv, body, code):
    r = srv.request("PUT", "/api/v1/config", body=body, headers={"Content-Type": "application/json"}, token=True)
    assert r.status == 400 and r.code == code, r.body


def test_body_limits_and_media_type(srv):
    big = b"{\"x\": \"" + b"a" * (70 * 1024) + b"\"}"
    r = srv.request("PUT", "/api/v1/config", body=big, headers={"Content-Type": "application/json"}, token=True)
    assert r.status == 413 and r.code == "body_too_large"
    r = srv.request("PUT", "/api/v1/config", body=b"{}", headers={"Content-Type": "text/plain"}, token=True)
    assert r.status == 415 and r.code == "unsupported_media_type"
    # A form post (what a CSRF page could send without a preflight) is refused for its type too.
    r = srv.request("POST", "/api/v1/acquisition/start", body=b"mode=rl",
                    headers={"Content-Type": "application/x-www-form-urlencoded"}, token=True)
    assert r.status == 415


def test_oversized_chunked_body_closes_the_connection(srv):
    head = (f"PUT /api/v1/config HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\nAuthorization: Bearer {srv.token}\r\n"
            "Content-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\n").encode()
    chunk = b"a" * 16384
    body = b"".join(b"%x\r\n" % len(chunk) + chunk + b"\r\n" for _ in range(8))
    out = hs.raw_exchange(srv.port, head + body + b"0\r\n\r\n")
    assert b" 200 " not in out.split(b"\r\n")[0]
    assert srv.get("/api/v1/status").status == 200


def test_unknown_routes_methods_and_ids(srv):
    for path in ("/nope", "/api/v1", "/api/v1/", "/api/v2/status", "/api/v1/status/", "/api/v1/volumes/1/mip.jpg"):
        r = srv.get(path)
        assert r.status == 404 and r.code == "not_found", path
    r = srv.get("/api/v1/acquisition/start")
    assert r.status == 405 and r.code == "method_not_allowed" and r.headers["allow"] == "POST"
    r = srv.request("DELETE", "/api/v1/status")
    assert r.status == 405 and "GET" in r.headers["allow"]
    r = srv.request("OPTIONS", "/api/v1/config")
    assert r.status == 405 and r.headers["allow"] == "GET, HEAD, PUT"
    for bad in ("abc", "0", "-1", "01", "1e3", "18446744073709551616"):
        r = srv.get(f"/api/v1/volumes/{bad}")
        assert r.status == 400 and r.code == "invalid_id", bad
    r = srv.get("/api/v1/volumes/18446744073709551615")
    assert r.status == 404 and r.code == "volume_not_found"
    r = srv.get("/api/v1/reconstruct/123456")
    assert r.status == 404 and r.code == "job_not_found"


@pytest.mark.parametrize("path", [
    "/../../../../etc/passwd", "/app.js/../../etc/passwd", "/%2e%2e/%2e%2e/etc/passwd",
    "/..%2f..%2f..%2fetc%2fpasswd", "/web/index.html", "/index.html", "//etc/passwd", "/style.css%00.html",
    "/api/v1/../../etc/passwd", "/%252e%252e/etc/passwd",
])
def test_path_traversal(srv, path):
    r = srv.get(path)
    assert r.status in (400, 404), (path, r.status)
    assert b"root:" not in r.body
    assert r.json()["error"]["code"] in ("not_found", "invalid_id")


def test_host_and_origin_checks(srv):
    r = srv.get("/api/v1/status", host="evil.example")
    assert r.status == 403 and r.code == "host_not_allowed"
    r = srv.get("/api/v1/status", host=f"attacker.test:{srv.port}")
    assert r.status == 403
    for ok in ("localhost", f"localhost:{srv.port}", "127.0.0.1", f"[::1]:{srv.port}"):
        assert srv.get("/api/v1/status", host=ok).status == 200, ok
    r = srv.request("POST", "/api/v1/acquisition/stop", body={}, token=True, headers={"Origin": "http://evil.example"})
    assert r.status == 403 and r.code == "origin_not_allowed"
    r = srv.get("/api/v1/status", headers={"Origin": "null"})
    assert r.status == 403
    r = srv.get("/api/v1/status", headers={"Origin": f"http://127.0.0.1:{srv.port}"})
    assert r.status == 200
    # HTTP/1.0 without Host.
    out = hs.raw_exchange(srv.port, b"GET /api/v1/status HTTP/1.0\r\n\r\n")
    assert out.startswith(b"HTTP/1.") and b" 400 " in out.split(b"\r\n")[0]
    assert b"missing_host" in out


def test_acquisition_volumes_match_ground_truth(srv, client):
    ensure_idle(client)
    r = srv.request("POST", "/api/v1/acquisition/start", body={"mode": "fast"}, token=True)
    assert r.status == 400 and r.json()["error"]["field"] == "mode"
    r = srv.request("POST", "/api/v1/acquisition/start", body={"frames": 9, "duration_s": 1}, token=True)
    assert r.status == 400 and r.json()["error"]["field"] == "duration_s"
    r = srv.request("POST", "/api/v1/acquisition/start", body={"colour": "red"}, token=True)
    assert r.status == 400 and r.code == "unknown_field"
    since = client.status()["last_volume_id"]
    r = srv.request("POST", "/api/v1/acquisition/start", body={"mode": "both", "rl_iterations": 2}, token=True)
    assert r.status == 202, r.body
    r = srv.request("POST", "/api/v1/acquisition/start", body={}, token=True)
    assert r.status == 409 and r.code == "already_acquiring"
    got = {}
    for ev in client.events(timeout=20 * SLOW):
        if ev.type == "volume-ready" and ev.data["id"] > since:
            got.setdefault(ev.data["mode"], ev.data["id"])
            if len(got) == 2:
                break
    assert set(got) == {"serenet", "rl"}, got
    assert srv.get("/api/v1/status").json()["state"] == "acquiring"
    r = srv.get(f"/api/v1/volumes?since={since}")
    ids = [v["id"] for v in r.json()["volumes"]]
    assert ids == sorted(ids) and all(i > since for i in ids) and got["rl"] in ids
    assert srv.get("/api/v1/volumes?since=x").status == 400
    assert srv.get("/api/v1/volumes?limit=0").status == 400

    errors = {}
    for mode, vid in got.items():
        raw = client.volume(vid, "raw")
        npy = client.volume(vid, "npy")
        ome = client.volume(vid, "ome-tiff")
        assert raw.data.dtype == np.float32 and raw.data.ndim == 3
        np.testing.assert_array_equal(raw.data, npy.data)
        np.testing.assert_array_equal(raw.data, ome.data)
        assert raw.mode == mode and raw.voxel_um[0] > 0
        gt = raw.metadata.get("ground_truth")
        if gt is None:
            pytest.skip("the target server's volumes carry no ground truth")
        truth = hs.render_ground_truth(raw.data.shape, gt)
        err = raw.data - truth
        psnr = 10 * np.log10(truth.max() ** 2 / np.mean(err ** 2))
        corr = np.corrcoef(raw.data.ravel(), truth.ravel())[0, 1]
        assert psnr > 30 and corr > 0.99, (mode, psnr, corr)
        errors[mode] = np.sqrt(np.mean(err ** 2))
    assert errors["rl"] < errors["serenet"], errors   # the accurate mode is the more accurate

    # The OME-TIFF's own metadata: OME-XML with the shape and physical voxel sizes.
    r = srv.get(f"/api/v1/volumes/{got['rl']}?format=ome-tiff")
    assert r.headers["content-type"] == "image/tiff"
    assert "immutable" in r.headers["cache-control"]
    with tifffile.TiffFile(io.BytesIO(r.body)) as tf:
        assert tf.is_ome
        meta = tifffile.xml2dict(tf.ome_metadata)["OME"]["Image"]["Pixels"]
        nz, ny, nx = raw.data.shape
        assert (meta["SizeZ"], meta["SizeY"], meta["SizeX"]) == (nz, ny, nx)
        assert abs(meta["PhysicalSizeZ"] - raw.voxel_um[0]) < 1e-6
        assert abs(meta["PhysicalSizeX"] - raw.voxel_um[2]) < 1e-6
        assert tf.series[0].axes == "ZYX"
    assert srv.get(f"/api/v1/volumes/{got['rl']}?format=jpeg").status == 400

    # Projections: exactly numpy's max projection mapped through numpy's percentiles.
    vol = client.volume(got["serenet"]).data
    for axis, proj in (("xy", vol.max(0)), ("xz", vol.max(1)), ("yz", vol.max(2))):
        r = srv.get(f"/api/v1/volumes/{got['serenet']}/mip.png?axis={axis}&lo=1&hi=99")
        assert r.status == 200 and r.headers["content-type"] == "image/png"
        img = np.asarray(Image.open(io.BytesIO(r.body)))
        assert img.dtype == np.uint8 and img.shape == proj.shape, (axis, img.shape)
        lo, hi = np.percentile(proj, [1, 99])
        want = np.clip(np.rint((proj.astype(np.float64) - lo) * 255 / (hi - lo)), 0, 255)
        assert np.max(np.abs(img.astype(int) - want)) <= 1, axis
        rlo, rhi = map(float, r.headers["x-slfm-display-range"].split())
        assert abs(rlo - lo) < 1e-3 * max(1, abs(lo)) and abs(rhi - hi) < 1e-3 * hi
    for bad in ("axis=zz", "lo=50&hi=10", "lo=-1", "hi=abc"):
        assert srv.get(f"/api/v1/volumes/{got['serenet']}/mip.png?{bad}").status == 400, bad

    r = srv.get("/api/v1/frames/latest.png?max_side=64")
    assert r.status == 200
    frame = Image.open(io.BytesIO(r.body))
    assert max(frame.size) <= 64 and len(r.headers["x-slfm-frame"].split()) == 2

    r = srv.request("POST", "/api/v1/acquisition/stop", body={}, token=True)
    assert r.status == 202
    client.wait_state("idle", timeout=10 * SLOW)
    r = srv.request("POST", "/api/v1/acquisition/stop", token=True)
    assert r.status == 409 and r.code == "not_acquiring"


def test_frame_limit_ends_the_acquisition(srv, client):
    ensure_idle(client)
    f0 = client.status()["counters"]["frames_in"]
    client.start(mode="serenet", frames=18)
    states = []
    for ev in client.events(timeout=15 * SLOW):
        if ev.type == "state-change":
            states.append(ev.data["to"])
            if ev.data["to"] == "idle":
                break
    assert states[-1:] == ["idle"], states
    assert client.status()["counters"]["frames_in"] - f0 == 18


def test_events_replay_and_heartbeat(srv, client):
    ensure_idle(client)
    # The newest event id before the start (replayed from the history), so that the stream opened after
    # the start replays what came after it: a short acquisition can reach "acquiring" before a stream
    # opened after start() is connected.
    before = max((ev.id for ev in client.events(timeout=1.0 * SLOW, last_event_id=1)), default=1)
    client.start(mode="serenet", frames=9)
    seen = []
    for ev in client.events(timeout=15 * SLOW, last_event_id=before):
        seen.append(ev)
        if ev.type == "state-change" and ev.data["to"] == "idle":
            break
    schema_of = {"volume-ready": "VolumeReadyEvent", "state-change": "StateChangeEvent", "error": "ErrorEvent"}
    for e in seen:   # every event's data against the spec's event schemas
        assert e.type in schema_of, e.type
        assert hs.schema_errors({"$ref": f"#/components/schemas/{schema_of[e.type]}"}, e.data) == [], e
    kinds = [e.data["to"] for e in seen if e.type == "state-change"]
    assert kinds == ["acquiring", "stopping", "idle"] or kinds == ["starting", "acquiring", "stopping", "idle"], kinds
    ids = [e.id for e in seen]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    # Reconnecting with Last-Event-ID replays what came after it.
    first = seen[0].id
    replay = []
    for ev in client.events(timeout=2, last_event_id=first):
        replay.append(ev.id)
        if ev.id == seen[-1].id:
            break
    assert replay == ids[1:], (replay, ids)
    if srv.is_mock:   # the mock runs with a 300 ms heartbeat
        out = hs.raw_exchange(srv.port, f"GET /api/v1/events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n".encode(),
                              timeout=1.0)
        assert b"text/event-stream" in out and b": heartbeat" in out


@needs_mock
def test_error_event_and_recovery(srv, client):
    ensure_idle(client)
    client.put_config({"simulate": {"fail_after_cycles": 1}})
    try:
        client.start(mode="serenet")
        errors, states = [], []
        for ev in client.events(timeout=15 * SLOW):
            if ev.type == "error":
                errors.append(ev.data)
            if ev.type == "state-change":
                states.append(ev.data["to"])
                if ev.data["to"] == "error":
                    break
        assert errors and errors[0]["code"] == "camera_timeout", errors
        assert client.status()["state"] == "error"
    finally:
        client.put_config({"simulate": {"fail_after_cycles": 0}})
    client.start(mode="serenet", frames=9)
    client.wait_state("idle", timeout=10 * SLOW)


def upload_frames(srv, rng):
    """9 raw frames the target accepts: the mock takes any size; slfmd its camera's frame size."""
    if srv.is_mock:
        return rng.integers(0, 4000, size=(9, 24, 20), dtype=np.uint16)
    size = srv.get("/api/v1/status").json()["devices"]["camera"]["frame_source"]["frame_size"]
    return rng.integers(90, 400, size=(9, size, size), dtype=np.uint16)


def test_reconstruct_upload(srv, client):
    ensure_idle(client)
    rng = np.random.default_rng(3)
    frames = upload_frames(srv, rng)
    buf = io.BytesIO()
    tifffile.imwrite(buf, frames, description=json.dumps({"sample": "beads"}), photometric="minisblack")
    r = srv.request("POST", "/api/v1/reconstruct?mode=both&kind=frames", body=buf.getvalue(),
                    headers={"Content-Type": "image/tiff"}, token=True)
    assert r.status == 202, r.body
    job = r.json()
    assert r.headers["location"] == job["status_url"]
    deadline = time.monotonic() + (15 if srv.is_mock else 240)  # slfmd: RL and SeReNet (first: prepare)
    while True:
        j = srv.get(job["status_url"]).json()
        if j["state"] in ("done", "failed") or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert j["state"] == "done" and len(j["volume_ids"]) == 2, j
    if srv.is_mock:   # the mock's documented "reconstruction": the mean over the pages
        v = client.volume(j["volume_ids"][0])
        np.testing.assert_allclose(v.data[0], frames.astype(np.float64).mean(0), rtol=1e-6)
        assert v.metadata["upload_metadata"] == {"sample": "beads"}
        # Through the client, from float32 views.
        vols = client.reconstruct(rng.random((5, 8, 8), dtype=np.float32), kind="views")
        assert len(vols) == 1 and vols[0].data.shape[1:] == (8, 8)
    else:  # slfmd: the pipeline's volumes of the upload, one per mode, on the light field's grid
        modes = set()
        for vid in j["volume_ids"]:
            v = client.volume(vid)
            assert v.data.shape[1:] == frames.shape[1:] and np.isfinite(v.data).all(), v.data.shape
            modes.add(v.metadata["mode"])
        assert modes == {"serenet", "rl"}, modes


@pytest.mark.parametrize("make,code", [
    (lambda: b"not a tiff at all", "bad_tiff"),
    (lambda: b"II*\x00\xff\xff\xff\x7f", "bad_tiff"),
    (lambda: tiff_bytes(np.zeros((9, 8, 8), np.uint16), compression="zlib"), "unsupported_tiff"),
    (lambda: tiff_bytes(np.zeros((8, 8, 3), np.uint8), photometric="rgb"), "unsupported_tiff"),
    (lambda: tiff_bytes(np.full((2, 4, 4), np.nan, np.float32)), "bad_tiff"),
    (lambda: tiff_bytes(np.zeros((5, 8, 8), np.uint16)), "wrong_page_count"),
])
def test_reconstruct_rejects_bad_uploads(srv, make, code):
    if code == "wrong_page_count" and not srv.is_mock:
        pytest.skip("page-count rules belong to the core")
    r = srv.request("POST", "/api/v1/reconstruct?kind=frames", body=make(),
                    headers={"Content-Type": "application/octet-stream"}, token=True)
    assert r.status == 400 and r.code == code, r.body


def tiff_bytes(a, **kw):
    buf = io.BytesIO()
    kw.setdefault("photometric", "minisblack")
    tifffile.imwrite(buf, a, **kw)
    return buf.getvalue()


def test_reconstruct_params_and_type(srv):
    body = tiff_bytes(np.zeros((9, 4, 4), np.uint16))
    for q, field in (("mode=auto", "mode"), ("rl_iterations=0", "rl_iterations"), ("kind=x", "kind")):
        r = srv.request("POST", f"/api/v1/reconstruct?{q}", body=body, headers={"Content-Type": "image/tiff"},
                        token=True)
        assert r.status == 400 and r.json()["error"]["field"] == field, q
    r = srv.request("POST", "/api/v1/reconstruct", body=body, headers={"Content-Type": "image/png"}, token=True)
    assert r.status == 415


def test_metrics(srv, client):
    assert srv.get("/api/v1/status").status == 200   # at least one completed request to count
    text = srv.get("/metrics").body.decode()
    families, samples = {}, {}
    for line in text.splitlines():
        if line.startswith("# TYPE"):
            _, _, name, kind = line.split()
            assert name not in families, f"family {name} declared twice"
            families[name] = kind
        elif line and not line.startswith("#"):
            name_labels, value = line.rsplit(" ", 1)
            samples[name_labels] = float(value)
    assert families["slfm_http_requests_total"] == "counter"
    assert families["slfm_http_request_duration_seconds"] == "histogram"
    for name, kind in families.items():
        if kind != "histogram":
            continue
        series = {}
        for k, v in samples.items():
            if k.startswith(name + "_bucket{"):
                labels = k[k.index("{") + 1:-1]
                rest = ",".join(p for p in labels.split(",") if not p.startswith("le="))
                series.setdefault(rest, []).append(v)
        for rest, counts in series.items():
            assert counts == sorted(counts), (name, rest)   # cumulative buckets
            assert samples[f"{name}_count{{{rest}}}" if rest else f"{name}_count"] == counts[-1]
    if srv.is_mock:
        assert samples["slfm_frames_in_total"] == client.status()["counters"]["frames_in"]
    assert srv.get("/api/v1/metrics").status == 200
    # An independent reader of the exposition format: the Prometheus project's own parser.
    from prometheus_client.parser import text_string_to_metric_families
    parsed = {f.name: f for f in text_string_to_metric_families(text)}
    assert parsed["slfm_http_request_duration_seconds"].type == "histogram"
    assert parsed["slfm_http_requests"].type == "counter"   # the parser strips _total
    assert len(parsed) == len(families)
    for f in parsed.values():
        assert f.samples and f.documentation, f.name


def test_modes_and_spec_and_page(srv):
    r = srv.get("/api/v1/modes")
    assert r.status in (200, 404)
    r = srv.get("/api/v1/openapi.json")
    with open(os.path.join(hs.ROOT, "proto", "openapi.json"), "rb") as f:
        assert r.body == f.read()
    r = srv.get("/")
    assert r.status == 200 and b"<html" in r.body
    csp = r.headers["content-security-policy"]
    assert "script-src 'self'" in csp and "frame-ancestors 'none'" in csp
    etag = r.headers["etag"]
    assert srv.get("/", headers={"If-None-Match": etag}).status == 304
    assert srv.get("/app.js").headers["content-type"].startswith("text/javascript")
    assert srv.get("/style.css").headers["content-type"].startswith("text/css")
    assert b"http://" not in srv.get("/").body.replace(b"http://www.w3.org", b"")   # nothing external


def test_keeps_acquiring_through_hostile_requests(srv, client):
    """Garbage, floods of bad requests and abrupt disconnects while acquiring: the rig keeps going."""
    ensure_idle(client)
    client.start(mode="serenet")
    client.wait_state("acquiring", timeout=10 * SLOW)
    f0 = client.status()["counters"]["frames_in"]
    junk = [b"\x00\x01\x02garbage\r\n\r\n", b"GET / HTTP/9.9\r\nHost: x\r\n\r\n",
            b"GET /" + b"a" * 100000 + b" HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n",
            b"POST /api/v1/config HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: -5\r\n\r\n",
            b"GET /api/v1/status HTTP/1.1\r\nHost: 127.0.0.1\r\n" + b"X-Long: " + b"b" * 70000 + b"\r\n\r\n",
            b"GET /api/v1/events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n"]
    for data in junk:
        hs.raw_exchange(srv.port, data, timeout=0.5)
    for _ in range(20):
        s = socket.create_connection(("127.0.0.1", srv.port))
        s.sendall(b"GET /api/v1/volumes/1?format=raw HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        s.close()
    for path in ("/nope", "/../etc/passwd", "/api/v1/volumes/x"):
        assert srv.get(path).status in (400, 404)
    time.sleep(0.5)
    s = client.status()
    assert s["state"] == "acquiring" and s["counters"]["frames_in"] > f0
    client.stop()
    client.wait_state("idle", timeout=10 * SLOW)


@needs_mock
def test_limits_of_a_strict_server(tmp_path):
    """A second server with small limits: per-IP connection cap, event-client cap, upload limit, idle
    timeout, and the token required for reads."""
    s = start_mock(tmp_path, "--per-ip", "4", "--max-event-clients", "2", "--max-upload-mb", "1",
                   "--timeout-s", "1", "--token-for-reads")
    try:
        assert s.get("/api/v1/status").status == 401
        assert s.get("/api/v1/status", token=True).status == 200
        assert s.get("/").status == 200          # the page itself holds no data
        assert s.get("/nope").status == 401      # unknown paths reveal nothing without the token
        # Upload limit (Content-Length known: a 413 before the body is read).
        head = (f"POST /api/v1/reconstruct HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {s.token}\r\n"
                f"Content-Type: image/tiff\r\nContent-Length: {1024 * 1024 + 1}\r\n\r\n").encode()
        out = hs.raw_exchange(s.port, head, timeout=3)   # the answer comes without the body being sent
        assert out.split(b"\r\n")[0].endswith(b" 413 Payload Too Large") or b" 413 " in out.split(b"\r\n")[0]
        assert b"body_too_large" in out
        # Event-client cap.
        conns = []
        for _ in range(2):
            c = socket.create_connection(("127.0.0.1", s.port))
            c.sendall(f"GET /api/v1/events HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {s.token}\r\n\r\n".encode())
            assert b" 200 " in c.recv(4096)
            conns.append(c)
        r = s.get("/api/v1/events", token=True)
        assert r.status == 503 and r.code == "too_many_clients"
        for c in conns:
            c.close()
        # A suspended stream's disconnect is seen at the next heartbeat (300 ms here); until then it
        # still counts against the per-IP cap.
        deadline = time.monotonic() + 10
        while s.get("/api/v1/status", token=True).json()["http"]["event_clients"] != 0:
            assert time.monotonic() < deadline, "closed event streams were never reaped"
            time.sleep(0.1)
        # Per-IP cap: with 4 kept-alive connections open (each proved open by a served request; a
        # connection the server is still tearing down may count for a moment, hence the retries), a
        # fifth is closed at once.
        def kept_alive():
            for _ in range(50):
                c = socket.create_connection(("127.0.0.1", s.port))
                c.settimeout(3)
                c.sendall(f"GET /api/v1/status HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                          f"Authorization: Bearer {s.token}\r\n\r\n".encode())
                data = b""
                while b"\r\n\r\n" not in data:
                    chunk = c.recv(65536)
                    if not chunk:
                        break
                    data += chunk
                if data.startswith(b"HTTP/1.1 200"):
                    head, _, body = data.partition(b"\r\n\r\n")
                    length = int([h for h in head.split(b"\r\n") if h.lower().startswith(b"content-length")][0].split(b":")[1])
                    while len(body) < length:
                        body += c.recv(65536)
                    return c
                c.close()
                time.sleep(0.1)
            raise AssertionError("could not open a connection under the cap")
        idle = [kept_alive() for _ in range(4)]
        extra = socket.create_connection(("127.0.0.1", s.port))
        extra.settimeout(3)
        extra.sendall(b"GET /api/v1/status HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        try:
            got = extra.recv(100)
        except ConnectionResetError:
            got = b""
        assert got == b"", got
        extra.close()
        # Idle connections are closed after the timeout (1 s here).
        t0 = time.monotonic()
        for c in idle:
            c.settimeout(10)
            assert c.recv(100) == b""
        assert time.monotonic() - t0 < 9
        for c in idle:
            c.close()
        # The server may still count the idle connections it has just closed for a moment, and close a new
        # one at once meanwhile (as above): retry until it serves.
        def status_now():
            try:
                return s.get("/api/v1/status", token=True, validate=False).status
            except ConnectionError:  # reset, or http.client.RemoteDisconnected (a subclass)
                return None
        deadline = time.monotonic() + 10
        while status_now() != 200:
            assert time.monotonic() < deadline
            time.sleep(0.1)
    finally:
        s.stop()


@needs_mock
def test_ipv6_loopback_listener(tmp_path):
    try:
        socket.socket(socket.AF_INET6).bind(("::1", 0))
    except OSError:
        pytest.skip("no IPv6 loopback here")
    s = start_mock(tmp_path, "--listen", "::1")
    try:
        c = socket.create_connection(("::1", s.port), timeout=5)
        c.sendall(f"GET /api/v1/status HTTP/1.1\r\nHost: [::1]:{s.port}\r\nConnection: close\r\n\r\n".encode())
        out = b""
        while chunk := c.recv(65536):
            out += chunk
        c.close()
        assert out.startswith(b"HTTP/1.1 200"), out[:100]   # loopback: reads need no token
    finally:
        s.stop()


@needs_mock
def test_world_readable_token_is_refused(tmp_path):
    state = tmp_path / "state"
    state.mkdir()
    (state / "token").write_text("ab" * 32 + "\n")
    os.chmod(state / "token", 0o644)
    r = subprocess.run([os.environ["SLFM_BIN"], "serve-mock", "--port", "0", "--state-dir", str(state)],
                       capture_output=True, text=True, timeout=20)
    assert r.returncode == 1
    assert "chmod 600" in r.stderr and "token" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_zz_every_operation_was_exercised():
    """Every operation in the spec got at least one documented success response in this run (against the
    mock: slfmd as the target skips the tests that need the mock's controls, which reach some of them)."""
    if hs.EXTERNAL:
        pytest.skip("the mock-only tests did not run against the external target")
    missing = []
    for path, item in hs.SPEC["paths"].items():
        for method in item:
            statuses = SEEN.get((method.upper(), path), set())
            if not any(200 <= st < 300 or st == 304 for st in statuses):
                missing.append(f"{method.upper()} {path}")
    # The event stream never ends, so it is read through raw sockets and the client (checked above).
    assert [m for m in missing if m != "GET /api/v1/events"] == [], missing


@needs_mock
def test_shutdown_ends_open_event_streams(tmp_path):
    """SIGTERM with event streams open (their connections suspended): every stream ends, exit 0."""
    s = start_mock(tmp_path, "--heartbeat-ms", "60000")
    socks = []
    for _ in range(3):
        c = socket.create_connection(("127.0.0.1", s.port), timeout=10)
        c.sendall(b"GET /api/v1/events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        assert b" 200 " in c.recv(4096)
        socks.append(c)
    time.sleep(0.2)   # all three are idle and suspended now
    t0 = time.monotonic()
    s.stop()          # asserts exit status 0
    assert time.monotonic() - t0 < 10
    for c in socks:
        rest = b""
        while True:
            chunk = c.recv(4096)
            if not chunk:
                break
            rest += chunk
        assert rest.endswith(b"0\r\n\r\n"), rest[-40:]   # the last chunk: the stream ended properly
        c.close()
