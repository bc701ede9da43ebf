"""slfm recon --method rl and slfm predao end to end on the small `test` preset, read back with tifffile:
the OME-TIFF volume (axes, shape, voxel sizes, the method's metadata), the DAO maps and preDAO shifts as
JSON, the two layouts of views.tif (all nnum^2 pages or the psf's views in channel order) giving the
same volume, NaN input sanitised with a warning, and one-line errors for bad inputs."""
import json
import os
import subprocess

import numpy as np
import pytest
import tifffile

SLFM = os.environ["SLFM_BIN"]


def run(*args):
    return subprocess.run([SLFM, *map(str, args)], capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("rl")
    r = run("sim", "--preset", "test", "--sample", "beads", "--seed", 5, "--size", 12, "--density", 200,
            "--psf-cache", d / "cache", "-o", d / "sim")
    assert r.returncode == 0, r.stderr
    r = run("psf", "--preset", "test", "-o", d / "psf49.tif", "-q")
    assert r.returncode == 0, r.stderr
    return d


def psf_views(path):
    with tifffile.TiffFile(path) as tf:
        meta = json.loads(tf.pages[0].description)
    return meta


def test_recon_rl_volume(data):
    out = data / "vol.ome.tif"
    r = run("recon", "--method", "rl", "--iters", 2, "--dao", "--dao-maps", data / "maps.json", "--report",
            data / "report.json", "--psf", data / "psf49.tif", data / "sim" / "views.tif", "-o", out, "-q")
    assert r.returncode == 0, r.stderr
    with tifffile.TiffFile(out) as tf:
        assert tf.is_ome
        vol = tf.asarray()
        ome = tf.ome_metadata
    assert vol.shape == (9, 52, 52) and vol.dtype == np.float32
    assert np.isfinite(vol).all() and vol.min() >= 0 and vol.max() > 0
    o = tifffile.xml2dict(ome)["OME"]
    pixels = o["Image"]["Pixels"]
    assert pixels["PhysicalSizeX"] == pytest.approx(100 / 13 / 63, rel=1e-9)
    assert pixels["PhysicalSizeZ"] == pytest.approx(0.5, rel=1e-12)
    mapann = o["StructuredAnnotations"]["MapAnnotation"]
    assert mapann["Namespace"] == "slfm/reconstruction"
    m = mapann["Value"]["M"]
    ann = {e["K"]: e["value"] for e in (m if isinstance(m, list) else [m])}
    meta = json.loads(ann["json"])
    assert meta["method"] == "rl" and meta["variant"] == "sequential" and meta["iterations"] == 2
    assert meta["dao"] is True and len(meta["views"]) == 49 and meta["background_source"] == "metadata"
    assert meta["background"] == pytest.approx(100.0)  # the simulated camera's read offset
    report = json.loads((data / "report.json").read_text())
    assert report["iterations"] == 2 and len(report["rel_change"]) == 2
    maps = json.loads((data / "maps.json").read_text())
    assert maps["tiles"] == 1 and len(maps["views"]) == 49 and maps["estimates"] == 1
    assert all(len(v["applied"]) == 1 for v in maps["views"])


def test_views_layouts_agree(data):
    """49 pages in the psf's channel order reconstruct exactly like the 169-page file."""
    views = tifffile.imread(data / "sim" / "views.tif")
    meta = psf_views(data / "psf49.tif")
    idx = [v["index"] for v in meta["views"]]
    assert len(idx) == 49
    with tifffile.TiffFile(data / "sim" / "views.tif") as tf:
        desc = tf.pages[0].description
    tifffile.imwrite(data / "views49.tif", views[idx].astype(np.float32), description=desc)
    a, b = data / "a.ome.tif", data / "b.ome.tif"
    for src, dst in ((data / "sim" / "views.tif", a), (data / "views49.tif", b)):
        r = run("recon", "--method", "rl", "--iters", 1, "--psf", data / "psf49.tif", src, "-o", dst, "-q")
        assert r.returncode == 0, r.stderr
    np.testing.assert_array_equal(tifffile.imread(a), tifffile.imread(b))


def rl_meta(path):
    with tifffile.TiffFile(path) as tf:
        m = tifffile.xml2dict(tf.ome_metadata)["OME"]["StructuredAnnotations"]["MapAnnotation"]["Value"]["M"]
    ann = {e["K"]: e["value"] for e in (m if isinstance(m, list) else [m])}
    return json.loads(ann["json"])


def test_reproducible_plans(data):
    """--reproducible (and SLFM_FFT_REPRODUCIBLE=1) make estimated FFT plans and say so in the metadata; runs
    in that mode give the same bytes. (On the 63x-1.4 preset at 18^2 views, measured plans changed one
    iteration by ~1e-5 of the peak between runs, docs/reconstruction-rl.md; this small preset's grids are
    planned alike either way, so the difference itself is not asserted here.)"""
    outs = []
    for i, (flag, env) in enumerate((("--reproducible", {}), ("--reproducible", {}), (None, {"SLFM_FFT_REPRODUCIBLE": "1"}),
                                     (None, {"SLFM_FFT_REPRODUCIBLE": "0"}))):
        out = data / f"rep{i}.ome.tif"
        args = [SLFM, "recon", "--method", "rl", "--iters", 2, "--tolerance", 0, "--psf", data / "psf49.tif",
                data / "sim" / "views.tif", "-o", out, "-q"] + ([flag] if flag else [])
        r = subprocess.run(list(map(str, args)), capture_output=True, text=True, timeout=600,
                           env={**os.environ, **env})
        assert r.returncode == 0, r.stderr
        outs.append(out)
    plans = [rl_meta(o)["fft_plans"] for o in outs]
    assert plans == ["estimated (reproducible)"] * 3 + ["measured"], plans
    vols = [tifffile.imread(o) for o in outs]
    np.testing.assert_array_equal(vols[0], vols[1])
    np.testing.assert_array_equal(vols[0], vols[2])


def test_predao_cli(data):
    out, shifts = data / "corrected.tif", data / "shifts.json"
    r = run("predao", "--psf", data / "psf49.tif", data / "sim" / "views.tif", "-o", out, "--shifts", shifts)
    assert r.returncode == 0, r.stderr
    views = tifffile.imread(data / "sim" / "views.tif")
    with tifffile.TiffFile(out) as tf:
        corr = tf.asarray()
        meta = json.loads(tf.pages[0].description)
    assert corr.shape == views.shape and np.isfinite(corr).all()
    s = json.loads(shifts.read_text())
    assert len(s["views"]) == 49 and s["views"][0]["u"] == 0 and s["views"][0]["v"] == 0
    assert s["views"][0]["applied"] == [0, 0]
    assert "predao" in meta and "simulation" in meta  # the input's metadata is kept
    # views outside the psf's selection pass unchanged; corrected views stay within their input range
    sel = {v["index"] for v in s["views"]}
    for p in range(views.shape[0]):
        if p not in sel:
            np.testing.assert_array_equal(corr[p], views[p])
        else:
            assert corr[p].min() >= views[p].min() - 1e-3 and corr[p].max() <= views[p].max() + 1e-3
    # then RL on the corrected views, and RL with --predao in one go, agree
    a, b = data / "pa.ome.tif", data / "pb.ome.tif"
    r = run("recon", "--method", "rl", "--iters", 1, "--psf", data / "psf49.tif", out, "-o", a, "-q")
    assert r.returncode == 0, r.stderr
    r = run("recon", "--method", "rl", "--iters", 1, "--predao", "--psf", data / "psf49.tif",
            data / "sim" / "views.tif", "-o", b, "-q")
    assert r.returncode == 0, r.stderr
    np.testing.assert_allclose(tifffile.imread(a), tifffile.imread(b), rtol=1e-5, atol=1e-6)


def test_predao_refocus_cli(data):
    """--refocus N: each view against the refocused light field over the PSF's parallax range; the shifts
    JSON says so, and RL with --predao --predao-refocus N in one go equals preDAO --refocus N then RL."""
    out, shifts = data / "corrected_rf.tif", data / "shifts_rf.json"
    r = run("predao", "--refocus", 5, "--psf", data / "psf49.tif", data / "sim" / "views.tif", "-o", out,
            "--shifts", shifts)
    assert r.returncode == 0, r.stderr
    s = json.loads(shifts.read_text())
    assert s["view_reference"] == "refocused light field" and s["refocus_planes"] == 5
    lo, hi = s["parallax_per_u"]
    assert lo < hi
    assert all(np.isfinite(v["applied"]).all() for v in s["views"])
    assert np.isfinite(tifffile.imread(out)).all()
    a, b = data / "rfa.ome.tif", data / "rfb.ome.tif"
    r = run("recon", "--method", "rl", "--iters", 1, "--psf", data / "psf49.tif", out, "-o", a, "-q")
    assert r.returncode == 0, r.stderr
    r = run("recon", "--method", "rl", "--iters", 1, "--predao", "--predao-refocus", 5, "--psf", data / "psf49.tif",
            data / "sim" / "views.tif", "-o", b, "-q")
    assert r.returncode == 0, r.stderr
    np.testing.assert_allclose(tifffile.imread(a), tifffile.imread(b), rtol=1e-5, atol=1e-6)
    r = run("predao", "--refocus", 1, "--psf", data / "psf49.tif", data / "sim" / "views.tif", "-o", out)
    assert r.returncode == 1 and "refocus_planes" in r.stderr and r.stderr.count("\n") == 1, r.stderr


def test_nan_input_sanitised(data):
    views = tifffile.imread(data / "sim" / "views.tif")
    views[84, 3, 4] = np.nan
    views[85, 0, 0] = np.inf
    tifffile.imwrite(data / "nan.tif", views)
    out = data / "nan.ome.tif"
    r = run("recon", "--method", "rl", "--iters", 1, "--psf", data / "psf49.tif", data / "nan.tif", "-o", out, "-q")
    assert r.returncode == 0, r.stderr
    assert "warning" in r.stderr and "non-finite" in r.stderr
    assert np.isfinite(tifffile.imread(out)).all()
    r = run("predao", "--psf", data / "psf49.tif", data / "nan.tif", "-o", data / "nan_pd.tif")
    assert r.returncode == 1 and "non-finite" in r.stderr and r.stderr.count("\n") == 1


def test_errors(data):
    views = tifffile.imread(data / "sim" / "views.tif")
    tifffile.imwrite(data / "bad.tif", views[:10])
    r = run("recon", "--method", "rl", "--psf", data / "psf49.tif", data / "bad.tif", "-o", data / "x.tif")
    assert r.returncode == 1 and "10 pages" in r.stderr and r.stderr.count("\n") == 1
    r = run("recon", "--method", "rl", "--iters", 0, "--psf", data / "psf49.tif", data / "bad.tif", "-o", "x")
    assert r.returncode == 2
    r = run("recon", "--method", "rl", "--roi", "0,0,5,6", "--psf", data / "psf49.tif", data / "sim" / "views.tif",
            "-o", data / "x.tif")
    assert r.returncode == 1 and "multiples of 3" in r.stderr
    r = run("recon", "--method", "nope", "--psf", data / "psf49.tif", data / "sim" / "views.tif", "-o", "x")
    assert r.returncode == 2 and "nope" in r.stderr
    r = run("recon", "--method", "rl", "--psf", data / "missing.tif", data / "sim" / "views.tif", "-o", "x")
    assert r.returncode == 1 and "missing.tif" in r.stderr
