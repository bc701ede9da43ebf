"""slfmd --sim records, read back by independent readers: tifffile sees each raw file as an OME series
(T, Y, X) of uint16; numpy decodes the simulated camera's test pattern from the pixels (header: magic,
frame id, galvo entry during the exposure; body: (x + 131 y + 977 id) & 0xffff) and the per-frame JSON in
each page's PageName tag must agree with it: same frame, same scan position (or -1), seq increasing.
The HTTP status validates against proto/openapi.json and its counters add up with acquisition.json."""
import glob
import json
import os
import signal
import subprocess
import tempfile
import time
import urllib.request

import numpy as np
import pytest
import tifffile

SLFMD = os.environ["SLFMD_BIN"]
SRC = os.environ["SLFM_SOURCE_ROOT"]
W, H = 64, 48


def start(tmp, extra=None):
    state = os.path.join(tmp, "state")
    cfg = {"state_dir": state, "listen": "127.0.0.1:0",
           "sim": {"source": "pattern", "sensor_width": W, "sensor_height": H},
           "camera": {"exposure_us": 2000, "frame_rate_hz": 100},
           "ring": {"bytes": 1 << 20}, "recorder": {"enabled": True, "rotate_bytes": 200000}}
    cfg.update(extra or {})
    path = os.path.join(tmp, "slfmd.json")
    with open(path, "w") as f:
        json.dump(cfg, f)
    log = open(os.path.join(tmp, "log.txt"), "w")
    p = subprocess.Popen([SLFMD, "--sim", "--config", path, "--start"], stderr=log, stdout=log)
    port = None
    for _ in range(600):
        time.sleep(0.05)
        with open(os.path.join(tmp, "log.txt")) as f:
            for line in f:
                if "listening on http://127.0.0.1:" in line:
                    port = int(line.split("127.0.0.1:")[1].split("/")[0])
        if port:
            break
    assert port, open(os.path.join(tmp, "log.txt")).read()
    return p, port, state


def status(port):
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/v1/status", timeout=10) as r:
        return json.load(r)


def decode_pattern(img):
    """The test pattern's header (drivers/test_pattern.h) from row 0, and whether the body is right."""
    hdr = bytes(int(v) & 0xFF for v in img[0, :48])
    assert hdr[:4] == b"SLTP", hdr[:8]
    scan = int.from_bytes(hdr[6:8], "little")
    fid = int.from_bytes(hdr[8:16], "little")
    y, x = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    body = ((x + 131 * y + 977 * fid) & 0xFFFF).astype(np.uint16)
    mask = np.ones(img.shape, bool)
    mask[0, :48] = False
    return fid, scan, bool(np.array_equal(img[mask], body[mask]))


def test_recording_read_back(tmp_path):
    p, port, state = start(str(tmp_path))
    try:
        t0 = time.time()
        while time.time() - t0 < 30 and status(port)["counters"]["frames_recorded"] < 60:
            time.sleep(0.05)
        st = status(port)
        import jsonschema
        spec = json.load(open(os.path.join(SRC, "proto", "openapi.json")))
        schema = dict(spec["components"]["schemas"]["Status"])
        schema["components"] = spec["components"]
        jsonschema.validate(st, schema)
        assert st["state"] == "acquiring" and st["simulated"]
    finally:
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=30) == 0
    (acq,) = glob.glob(os.path.join(state, "recordings", "acq-000001-*"))
    summary = json.load(open(os.path.join(acq, "acquisition.json")))
    assert summary["state"] == "complete" and summary["frames_not_recorded"] == 0
    files = sorted(glob.glob(os.path.join(acq, "raw-*.ome.tif")))
    assert len(files) >= 2 and [os.path.basename(f) for f in files] == [x["file"] for x in summary["files"]]
    pages = 0
    last_seq = -1
    for f in files:
        with tifffile.TiffFile(f) as t:
            assert t.is_ome
            s = t.series[0]
            # tifffile squeezes a file of one frame to YX.
            assert s.axes == ("TYX" if len(t.pages) > 1 else "YX") and s.dtype == np.uint16 and s.shape[-2:] == (H, W)
            data = s.asarray().reshape(-1, H, W)
            assert data.shape[0] == len(t.pages)
            for i in range(len(t.pages)):
                page = t.pages[i]
                page = page if isinstance(page, tifffile.TiffPage) else page.aspage()
                meta = json.loads(page.tags["PageName"].value)
                fid, scan, body_ok = decode_pattern(data[i])
                assert body_ok, (f, i)
                assert meta["frame_id"] == fid
                assert meta["scan_index"] in (scan, -1), (meta, scan)
                assert meta["seq"] > last_seq
                last_seq = meta["seq"]
                assert meta["status"] == "ok" and meta["acquisition"] == 1
                pages += 1
            ome = t.ome_metadata
            assert f'SizeT="{len(t.pages)}"' in ome and "slfm/raw-frames" in ome
    assert pages == summary["frames_recorded"] >= 60


def test_bad_config_is_one_line(tmp_path):
    path = os.path.join(str(tmp_path), "bad.json")
    with open(path, "w") as f:
        json.dump({"camera": {"pixel_format": "Mono10"}}, f)
    r = subprocess.run([SLFMD, "--sim", "--config", path, "--check-config"], capture_output=True, text=True,
                       timeout=30)
    assert r.returncode == 1
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("<3>") and "camera.pixel_format" in lines[0] and "Mono10" in lines[0]
