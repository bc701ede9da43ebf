"""slfm realign from the command line, checked with tifffile and numpy: the realignment convention computed
independently here, sliding-window output, calibration of a synthetic non-integer grid, and one-line errors
for bad inputs (wrong page count or size, truncated TIFF, non-finite values, invalid optics, unknown flags)."""
import json
import os
import subprocess

import numpy as np
import tifffile

SLFM = os.environ["SLFM_BIN"]
ORDER = [6, 7, 8, 5, 2, 1, 0, 3, 4]
NNUM, C = 13, 6


def run(*args):
    return subprocess.run([SLFM, *map(str, args)], capture_output=True, text=True, timeout=120)


def expected_views(frames, rows, cols, order=ORDER):
    v = np.zeros((NNUM * NNUM, 3 * rows, 3 * cols), np.float32)
    for t, k in enumerate(order):
        i, j = divmod(k, 3)
        # frame[p*13 + U, q*13 + V] -> view[U*13 + V, 3p+i, 3q+j]
        f = frames[t, : rows * NNUM, : cols * NNUM].reshape(rows, NNUM, cols, NNUM)
        v[:, i::3, j::3] = f.transpose(1, 3, 0, 2).reshape(NNUM * NNUM, rows, cols)
    return v


def one_line_error(r, *words):
    assert r.returncode != 0
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert len(lines) >= 1 and lines[0].startswith("slfm realign: "), r.stderr
    for w in words:
        assert w in lines[0], (w, r.stderr)


def test_convention_and_metadata(tmp_path):
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 4000, (9, 4 * NNUM + 3, 5 * NNUM + 1)).astype(np.uint16)
    tifffile.imwrite(tmp_path / "raw.tif", frames)
    r = run("realign", "--preset", "test", tmp_path / "raw.tif", "-o", tmp_path / "v.tif")
    assert r.returncode == 0, r.stderr
    with tifffile.TiffFile(tmp_path / "v.tif") as tf:
        v = tf.asarray()
        meta = json.loads(tf.pages[0].description)
    assert v.shape == (169, 12, 15)
    np.testing.assert_array_equal(v, expected_views(frames.astype(np.float32), 4, 5))
    assert meta["scan_order"] == ORDER and meta["grid_source"] == "integer"
    assert meta["lenslet_grid"]["rows"] == 4 and meta["lenslet_grid"]["cols"] == 5


def test_scan_order_from_metadata(tmp_path):
    rng = np.random.default_rng(1)
    frames = rng.random((9, 2 * NNUM, 3 * NNUM)).astype(np.float32)
    order = [0, 1, 2, 3, 4, 5, 6, 7, 8]
    tifffile.imwrite(tmp_path / "raw.tif", frames, description=json.dumps({"scan_order": order}))
    r = run("realign", "--preset", "test", tmp_path / "raw.tif", "-o", tmp_path / "v.tif")
    assert r.returncode == 0, r.stderr
    np.testing.assert_array_equal(tifffile.imread(tmp_path / "v.tif"), expected_views(frames, 2, 3, order))


def test_sliding(tmp_path):
    rng = np.random.default_rng(2)
    T = 12
    frames = rng.random((T, 2 * NNUM, 2 * NNUM)).astype(np.float32)
    tifffile.imwrite(tmp_path / "raw.tif", frames)
    r = run("realign", "--preset", "test", "--sliding", tmp_path / "raw.tif", "-o", tmp_path / "v.tif")
    assert r.returncode == 0, r.stderr
    v = tifffile.imread(tmp_path / "v.tif").reshape(T - 8, 169, 6, 6)
    for f in range(T - 8):
        cycle = np.empty((9, 2 * NNUM, 2 * NNUM), np.float32)
        for s in range(f, f + 9):  # frame s sits at time s % 9 of a cycle
            cycle[s % 9] = frames[s]
        np.testing.assert_array_equal(v[f], expected_views(cycle, 2, 2))


def lenslet_frame(h, w, pitch, rot, oy, ox, rng):
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    c, s = np.cos(rot), np.sin(rot)
    dy, dx = (y - oy) / pitch, (x - ox) / pitch
    a, b = dy * c - dx * s, dy * s + dx * c
    r = np.hypot(a - np.round(a), b - np.round(b)) * pitch
    img = 300 * 0.5 * (1 - np.tanh((r - 0.44 * pitch) / 0.7)) + 5
    return rng.poisson(img).astype(np.uint16)


def test_calibrate_and_save_grid(tmp_path):
    rng = np.random.default_rng(3)
    pitch, rot = 13.21, np.deg2rad(0.4)
    frames = np.stack([lenslet_frame(300, 320, pitch, rot, 5.5, 8.25, rng) for _ in range(9)])
    tifffile.imwrite(tmp_path / "raw.tif", frames)
    r = run("realign", "--preset", "test", "--calibrate", tmp_path / "raw.tif", "-o", tmp_path / "v.tif",
            "--save-grid", tmp_path / "grid.json")
    assert r.returncode == 0, r.stderr
    g = json.load(open(tmp_path / "grid.json"))
    assert abs(g["pitch"] - pitch) < 0.005
    assert abs(g["rotation_deg"] - 0.4) < 0.02
    # Lenslet (0,0) lies on the true lattice.
    c, s = np.cos(rot), np.sin(rot)
    dy, dx = (g["offset_y"] - 5.5) / pitch, (g["offset_x"] - 8.25) / pitch
    a, b = dy * c - dx * s, dy * s + dx * c
    assert np.hypot(a - round(a), b - round(b)) * pitch < 0.1
    meta = json.loads(tifffile.TiffFile(tmp_path / "v.tif").pages[0].description)
    assert meta["grid_source"] == "calibrated"
    # The saved grid can be given back.
    r = run("realign", "--preset", "test", "--grid", tmp_path / "grid.json", tmp_path / "raw.tif", "-o", tmp_path / "v2.tif")
    assert r.returncode == 0, r.stderr
    np.testing.assert_array_equal(tifffile.imread(tmp_path / "v2.tif"), tifffile.imread(tmp_path / "v.tif"))


def test_bad_inputs(tmp_path):
    ok = np.zeros((9, 26, 26), np.uint16)
    tifffile.imwrite(tmp_path / "raw.tif", ok)
    out = tmp_path / "v.tif"
    tifffile.imwrite(tmp_path / "eight.tif", ok[:8])
    one_line_error(run("realign", "--preset", "test", tmp_path / "eight.tif", "-o", out), "eight.tif", "8 pages")
    tifffile.imwrite(tmp_path / "tiny.tif", np.zeros((9, 10, 10), np.uint16))
    one_line_error(run("realign", "--preset", "test", tmp_path / "tiny.tif", "-o", out), "tiny.tif", "lenslet")
    bad = np.zeros((9, 26, 26), np.float32)
    bad[3, 5, 7] = np.nan
    tifffile.imwrite(tmp_path / "nan.tif", bad)
    one_line_error(run("realign", "--preset", "test", tmp_path / "nan.tif", "-o", out), "nan.tif", "page 3", "not finite")
    data = open(tmp_path / "raw.tif", "rb").read()
    open(tmp_path / "trunc.tif", "wb").write(data[: len(data) // 2])
    one_line_error(run("realign", "--preset", "test", tmp_path / "trunc.tif", "-o", out), "trunc.tif")
    (tmp_path / "optics.json").write_text('{"na": 1.6}')
    one_line_error(run("realign", "--preset", "test", "--config", tmp_path / "optics.json", tmp_path / "raw.tif", "-o", out),
                   "na")
    (tmp_path / "grid.json").write_text('{"offset_y": 6, "offset_x": 6, "pitch": 13, "rows": 2, "cols": 2, "tilt": 1}')
    one_line_error(run("realign", "--preset", "test", "--grid", tmp_path / "grid.json", tmp_path / "raw.tif", "-o", out),
                   "grid.json", "tilt")
    (tmp_path / "grid.json").write_text('{"offset_y": 6, "offset_x": 6, "pitch": 13, "rows": 3, "cols": 2}')
    one_line_error(run("realign", "--preset", "test", "--grid", tmp_path / "grid.json", tmp_path / "raw.tif", "-o", out),
                   "raw.tif", "outside")
    r = run("realign", "--preset", "test", "--frobnicate", tmp_path / "raw.tif", "-o", out)
    assert r.returncode == 2 and "--frobnicate" in r.stderr
    r = run("realign", "--preset", "nope", tmp_path / "raw.tif", "-o", out)
    one_line_error(r, "nope")
    assert not out.exists()
