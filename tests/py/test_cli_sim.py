"""slfm sim and slfm demo end to end on the small `test` preset, checked with tifffile and numpy: output
shapes and metadata, raw frames realigned == views.tif, the photon scale, determinism (same seed -> same
bytes, different thread counts -> same bytes), the PSF cache, motion metadata, the MIP picture, and
one-line errors for bad inputs."""
import json
import os
import subprocess

import numpy as np
import pytest
import tifffile

SLFM = os.environ["SLFM_BIN"]
ORDER = [6, 7, 8, 5, 2, 1, 0, 3, 4]
NNUM = 13


def run(*args, env=None):
    e = dict(os.environ)
    if env:
        e.update(env)
    return subprocess.run([SLFM, *map(str, args)], capture_output=True, text=True, timeout=600, env=e)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("psfcache")


def sim(out, cache, *extra, env=None):
    r = run("sim", "--preset", "test", "--sample", "beads", "--seed", 3, "--size", 12, "--density", 200,
            "--psf-cache", cache, "-o", out, *extra, env=env)
    assert r.returncode == 0, r.stderr
    return r


def realign(frames, rows, cols):
    v = np.zeros((NNUM * NNUM, 3 * rows, 3 * cols), np.float32)
    for t, k in enumerate(ORDER):
        i, j = divmod(k, 3)
        f = frames[t].reshape(rows, NNUM, cols, NNUM)
        v[:, i::3, j::3] = f.transpose(1, 3, 0, 2).reshape(NNUM * NNUM, rows, cols)
    return v


def test_sim_outputs(tmp_path, cache):
    sim(tmp_path / "a", cache)
    with tifffile.TiffFile(tmp_path / "a" / "gt.tif") as tf:
        gt = tf.asarray()
        gmeta = json.loads(tf.pages[0].description)
    with tifffile.TiffFile(tmp_path / "a" / "raw.tif") as tf:
        raw = tf.asarray()
        rmeta = json.loads(tf.pages[0].description)
        assert raw.dtype == np.uint16
    views = tifffile.imread(tmp_path / "a" / "views.tif")
    assert gt.shape == (9, 52, 52) and raw.shape == (9, 52, 52) and views.shape == (169, 12, 12)
    assert gt.sum() > 0 and np.isfinite(views).all()
    np.testing.assert_array_equal(views, realign(raw.astype(np.float32), 4, 4))
    assert rmeta["scan_order"] == ORDER and rmeta["kind"] == "slfm-raw" and gmeta["kind"] == "slfm-ground-truth"
    s = rmeta["simulation"]
    assert s["sample"]["kind"] == "beads" and s["seed"] == "3" and s["measurement"]["photons"] == 1000
    assert s["measurement"]["noise"]["read_offset_adu"] == 100
    # Photon scale: the 99.9th percentile of the expected frames is 1000 photons, so the bright tail of the
    # raw frames (minus the 100 ADU offset) is around 1000.
    q = np.quantile(raw.astype(np.float64) - 100, 0.999)
    assert 800 < q < 1300, q
    # Light reaches the central views far more than the corners (the optics' aperture).
    centre, corner = views[6 * 13 + 6].mean(), views[0].mean()
    assert centre > corner + 1


def test_determinism_and_cache(tmp_path, cache):
    r1 = sim(tmp_path / "a", cache, env={"OMP_NUM_THREADS": "1"})
    r2 = sim(tmp_path / "b", cache, env={"OMP_NUM_THREADS": "2"})
    assert "loaded" in r2.stderr  # the PSF came from the cache the first run filled
    for name in ("gt.tif", "raw.tif", "views.tif"):
        a = tifffile.imread(tmp_path / "a" / name)
        b = tifffile.imread(tmp_path / "b" / name)
        np.testing.assert_array_equal(a, b)
    r3 = run("sim", "--preset", "test", "--sample", "beads", "--seed", 4, "--size", 12, "--density", 200,
             "--psf-cache", cache, "-o", tmp_path / "c")
    assert r3.returncode == 0, r3.stderr
    assert not np.array_equal(tifffile.imread(tmp_path / "a" / "raw.tif"), tifffile.imread(tmp_path / "c" / "raw.tif"))
    assert len(list(cache.glob("psf-*.tif"))) >= 1


def test_motion_and_samples(tmp_path, cache):
    for kind in ("bubbles", "bubtub"):  # tubes: tests/test_sample.c
        r = run("sim", "--preset", "test", "--sample", kind, "--seed", 1, "--size", 12, "--psf-cache", cache,
                "--motion", 6, "--mip", "-o", tmp_path / kind)
        assert r.returncode == 0, r.stderr
        meta = json.loads(tifffile.TiffFile(tmp_path / kind / "raw.tif").pages[0].description)
        m = meta["simulation"]["measurement"]["motion"]
        assert m["rigid_px"] == 6 and m["nonrigid_px"] == 3 and len(m["frames"]) == 9
        assert m["frames"][4]["peak_px"] == 0 and m["frames"][0]["peak_px"] > 5
        png = open(tmp_path / kind / "mip.png", "rb").read(8)
        assert png == b"\x89PNG\r\n\x1a\n"


def test_aberration(tmp_path, cache):
    sim(tmp_path / "ab", cache, "--aberration-rms", 0.2)
    meta = json.loads(tifffile.TiffFile(tmp_path / "ab" / "raw.tif").pages[0].description)
    ab = meta["simulation"]["aberration"]
    assert abs(ab["rms_waves"] - 0.2) < 1e-9
    assert sorted(int(k) for k in ab["noll"]) == list(range(5, 16))
    assert abs(np.sqrt(sum(c * c for c in ab["noll"].values())) - 0.2) < 1e-9
    sim(tmp_path / "ideal", cache)
    a = tifffile.imread(tmp_path / "ab" / "views.tif")
    b = tifffile.imread(tmp_path / "ideal" / "views.tif")
    assert not np.array_equal(a, b)
    assert len(list(cache.glob("psf-*.tif"))) == 2  # the aberrated PSF is cached under its own key


def one_line_error(r, *words):
    assert r.returncode != 0
    # Progress lines ("slfm: ...") may come first; the error is exactly one "slfm sim: ..." line.
    lines = [l for l in r.stderr.splitlines() if l.startswith("slfm sim")]
    assert len(lines) == 1, r.stderr
    for w in words:
        assert w in lines[0], (w, r.stderr)


def test_bad_inputs(tmp_path, cache):
    out = tmp_path / "o"
    base = ["sim", "--preset", "test", "--seed", 1, "--size", 12, "--psf-cache", cache, "-o", out]
    one_line_error(run(*base, "--sample", "cells"), "cells")
    one_line_error(run(*base, "--sample", "beads", "--size", 13), "--size", "13")
    (tmp_path / "optics.json").write_text('{"nnum": 12}')
    one_line_error(run(*base, "--sample", "beads", "--config", tmp_path / "optics.json"), "nnum")
    r = run(*base, "--sample", "beads", "--photonz", 3)
    assert r.returncode == 2 and "--photonz" in r.stderr
    one_line_error(run(*base, "--sample", "beads", "--photons", 0), "photons")
    # A truncated PSF file and one that is not a PSF.
    psf = next(cache.glob("psf-*.tif"))
    data = psf.read_bytes()
    (tmp_path / "trunc.tif").write_bytes(data[: len(data) // 3])
    one_line_error(run(*base, "--sample", "beads", "--psf", tmp_path / "trunc.tif"), "trunc.tif")
    tifffile.imwrite(tmp_path / "notpsf.tif", np.zeros((3, 5, 5), np.float32))
    one_line_error(run(*base, "--sample", "beads", "--psf", tmp_path / "notpsf.tif"), "notpsf.tif")
    one_line_error(run(*base, "--sample", "beads", "--psf", psf, "--aberration-rms", 0.1), "aberration")
    assert not (out / "raw.tif").exists()
