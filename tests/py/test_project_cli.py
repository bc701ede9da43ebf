"""`slfm project` end to end: a PSF written by `slfm psf`, a volume written by tifffile, the views read back
by tifffile and compared with the forward model written independently in PyTorch (per-depth convolution
with the file's kernels, sum over depths, bilinear resize with align_corners=False to round(H * scan /
nnum)); the page order and metadata; one-line errors for bad input."""
import json
import os
import subprocess
import tempfile

import numpy as np
import tifffile
import torch
import torch.nn.functional as F

SLFM = os.environ["SLFM_BIN"]

# Small and fast: 7 x 7 angles, 3 x 3 scan, 5 views, 3 depths.
OPTICS = {
    "na": 0.5, "n": 1.0, "wavelength_um": 0.5, "magnification": 20, "mla_pitch_um": 50,
    "mla_focal_um": 1000, "nnum": 7, "scan": 3, "z_min_um": -1, "z_max_um": 1, "z_step_um": 1,
    "view_radius": 1, "oversampling": 3, "lenslet": "square",
}


def run(*args):
    return subprocess.run([SLFM, *args], capture_output=True, text=True)


def make_psf(tmp):
    cfg = os.path.join(tmp, "optics.json")
    with open(cfg, "w") as f:
        json.dump(OPTICS, f)
    psf = os.path.join(tmp, "psf.tif")
    r = run("psf", "--config", cfg, "-o", psf, "--quiet")
    assert r.returncode == 0, r.stderr
    with tifffile.TiffFile(psf) as tf:
        meta = json.loads(tf.pages[0].description)
        # PSF files v2: page view*ndepths + depth, each kernel in its own depth's size (2r+1)^2.
        pages = [page.asarray() for page in tf.pages]
    kernels = [pages[a * meta["ndepths"]:(a + 1) * meta["ndepths"]] for a in range(meta["nviews"])]
    return psf, kernels, meta


def reference(vol, kernels, radius, nviews, mh, mw):
    x = torch.tensor(vol, dtype=torch.float64)
    out = []
    for a in range(nviews):
        acc = 0
        for d, r in enumerate(radius):
            assert kernels[a][d].shape == (2 * r + 1, 2 * r + 1)
            k = torch.tensor(kernels[a][d], dtype=torch.float64)
            acc = acc + F.conv2d(x[d][None, None], torch.flip(k, (0, 1))[None, None], padding=r)[0, 0]
        out.append(acc)
    return F.interpolate(torch.stack(out)[None], size=(mh, mw), mode="bilinear", align_corners=False)[0].numpy()


def test_project_matches_torch():
    with tempfile.TemporaryDirectory() as tmp:
        psf, kernels, meta = make_psf(tmp)
        nviews, ndepths = meta["nviews"], meta["ndepths"]
        h, w = 28, 35
        vol = np.random.default_rng(5).random((ndepths, h, w)).astype(np.float32)
        vpath, out = os.path.join(tmp, "vol.tif"), os.path.join(tmp, "views.tif")
        tifffile.imwrite(vpath, vol, photometric="minisblack")
        r = run("project", "--psf", psf, vpath, "-o", out)
        assert r.returncode == 0, r.stderr
        with tifffile.TiffFile(out) as tf:
            views = tf.asarray()
            vmeta = json.loads(tf.pages[0].description)
        mh, mw = round(h * 3 / 7), round(w * 3 / 7)
        assert views.shape == (nviews, mh, mw) and views.dtype == np.float32
        assert vmeta["kind"] == "slfm-views"
        assert vmeta["views"] == meta["views"]  # page k is psf view k
        assert (vmeta["height"], vmeta["width"]) == (mh, mw)
        ref = reference(vol, kernels, meta["radius"], nviews, mh, mw)
        np.testing.assert_allclose(views, ref, rtol=0, atol=2e-6 * np.abs(ref).max())

        # --views N keeps the first N pages; --size N sets the grid.
        r = run("project", "--psf", psf, vpath, "-o", out, "--views", "2", "--size", "9")
        assert r.returncode == 0, r.stderr
        two = tifffile.imread(out)
        ref9 = reference(vol, kernels, meta["radius"], 2, 9, 9)
        np.testing.assert_allclose(two, ref9, rtol=0, atol=2e-6 * np.abs(ref9).max())


def test_project_errors():
    with tempfile.TemporaryDirectory() as tmp:
        psf, _, meta = make_psf(tmp)
        vpath, out = os.path.join(tmp, "vol.tif"), os.path.join(tmp, "views.tif")
        tifffile.imwrite(vpath, np.ones((meta["ndepths"] + 1, 14, 14), np.float32), photometric="minisblack")
        r = run("project", "--psf", psf, vpath, "-o", out)
        assert r.returncode == 1 and "pages, but the psf" in r.stderr and vpath in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
        bad = np.ones((meta["ndepths"], 14, 14), np.float32)
        bad[1, 3, 4] = np.nan
        tifffile.imwrite(vpath, bad, photometric="minisblack")
        r = run("project", "--psf", psf, vpath, "-o", out)
        assert r.returncode == 1 and "non-finite" in r.stderr and vpath in r.stderr
        r = run("project", "--psf", psf, vpath, "-o", out, "--views", "99")
        assert r.returncode == 1 and "--views '99'" in r.stderr
        r = run("project", "--psf", psf, vpath)
        assert r.returncode == 2 and "-o is required" in r.stderr
        r = run("project", "--psf", os.path.join(tmp, "missing.tif"), vpath, "-o", out)
        assert r.returncode == 1 and "missing.tif" in r.stderr
        r = run("project", "--psf", psf, vpath, "-o", out, "--bogus")
        assert r.returncode == 2 and "--bogus" in r.stderr
        assert not os.path.exists(out)
