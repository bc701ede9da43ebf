"""Independent checks of slfm's PSF files, centroid tables, `slfm psf` and the objective's Debye field.

- tifffile reads psf.tif page by page, each kernel in its own depth's size (pages of one size form a
  series), with JSON metadata that describe it; without a threshold numpy's centres of mass of the
  kernels equal the file's and c.json's centroid tables (the un-thresholded light's), which the default
  threshold leaves unchanged.
- `slfm psf` writes both files, and fails with one line naming the flag, file or field for bad input.
- The high-NA Debye field (1.4 / 1.515) equals an independent numpy evaluation of the 2-D pupil integral
  (plane waves summed over theta and phi, no Bessel function), and so does its FWHM.
"""
import json
import os
import subprocess
import tempfile

import numpy as np
import tifffile

SLFM = os.environ["SLFM_BIN"]
IO_TOOL = os.environ["SLFM_TEST_PSF_IO"]
DEBYE_TOOL = os.environ["SLFM_TEST_DEBYE"]

SMALL_OPTICS = {
    "na": 0.5, "n": 1.0, "wavelength_um": 0.5, "magnification": 20, "mla_pitch_um": 50,
    "mla_focal_um": 1000, "nnum": 7, "scan": 1, "z_min_um": -1, "z_max_um": 1, "z_step_um": 1,
    "view_radius": 1, "oversampling": 3, "lenslet": "square",
}


def spiral_views(nnum, radius):
    """The contract's rule, written independently: square spiral from (0,0), first step (0,+1), clockwise."""
    c = nnum // 2
    out, u, v = [(0, 0)], 0, 0
    dirs = [(0, 1), (1, 0), (0, -1), (-1, 0)]
    leg, d, visited = 1, 0, 1
    while visited < nnum * nnum:
        for _ in range(2):
            for _ in range(leg):
                u, v = u + dirs[d][0], v + dirs[d][1]
                if -c <= u <= c and -c <= v <= c:
                    visited += 1
                    if u * u + v * v <= radius * radius:
                        out.append((u, v))
            d = (d + 1) % 4
        leg += 1
    return [(u, v, (u + c) * nnum + (v + c)) for u, v in out]


def centre_of_mass(kernel, r):
    ys, xs = np.mgrid[-r:r + 1, -r:r + 1]
    s = kernel.sum(dtype=np.float64)
    return (kernel * ys).sum(dtype=np.float64) / s, (kernel * xs).sum(dtype=np.float64) / s


def read_psf(path):
    """Every page with its own shape, the metadata, and the series tifffile forms (pages of one size)."""
    with tifffile.TiffFile(path) as tf:
        assert tf.is_bigtiff
        assert not tf.is_shaped  # pages of several sizes are no single shaped array
        meta = json.loads(tf.pages[0].description)
        kernels = [page.asarray() for page in tf.pages]
        series = [(lvl.shape, len(lvl.pages)) for s in tf.series for lvl in s.levels]
    return kernels, meta, series


def check_psf_file(path, centroids_path, nnum, view_radius):
    kernels, meta, series = read_psf(path)
    nviews, ndepths = meta["nviews"], meta["ndepths"]
    assert meta["slfm"] == {"kind": "psf", "version": 2}
    assert "shape" not in meta and "side" not in meta
    assert len(kernels) == nviews * ndepths
    # tifffile's series (one per page size, some as pyramid levels) hold every page once.
    assert sum(n for _, n in series) == len(kernels)
    sides = {2 * r + 1 for r in meta["radius"]}
    assert all(shape[-2:] in {(s, s) for s in sides} for shape, _ in series)
    views = [(v["u"], v["v"], v["index"]) for v in meta["views"]]
    assert views == spiral_views(nnum, view_radius)
    optics = meta["optics"]
    z = optics["z_min_um"] + optics["z_step_um"] * np.arange(ndepths)
    np.testing.assert_allclose(meta["z_um"], z, atol=1e-9)
    np.testing.assert_allclose(meta["volume_pixel_um"],
                               optics["mla_pitch_um"] / (optics["nnum"] * optics["magnification"]), rtol=1e-12)
    assert len(meta["zernike_waves"]) == 38
    assert meta["centroid_of"] == "light"
    cent = np.array(meta["centroid_px"])
    assert cent.shape == (nviews, ndepths, 2)
    kernel_com = np.zeros_like(cent)
    for d, r in enumerate(meta["radius"]):
        depth = [kernels[a * ndepths + d] for a in range(nviews)]
        flux = 0.0
        for a, k in enumerate(depth):
            assert k.shape == (2 * r + 1, 2 * r + 1) and k.dtype == np.float32
            assert np.isfinite(k).all() and (k >= 0).all()
            flux += k.sum(dtype=np.float64)
            kernel_com[a, d] = centre_of_mass(k, r)
        # Flux: at most one photon per source position and view pixel.
        assert 0 < flux <= nnum * nnum
    # The light's centroid sits within the kernel's own centre of mass up to the threshold's bias.
    assert np.abs(cent - kernel_com).max() < 0.25
    with open(centroids_path) as f:
        c = json.load(f)
    assert sorted(c) == sorted(["views", "z_um", "shift_px", "nnum", "scan", "volume_pixel_um"])
    assert [(v["u"], v["v"], v["index"]) for v in c["views"]] == views
    np.testing.assert_allclose(c["shift_px"], cent, atol=1e-6)
    np.testing.assert_allclose(c["z_um"], meta["z_um"], atol=1e-8)
    assert c["nnum"] == nnum and c["scan"] == optics["scan"]
    return kernels, meta, kernel_com


def test_library_files_read_by_tifffile():
    with tempfile.TemporaryDirectory() as d:
        subprocess.run([IO_TOOL, d], check=True)
        kernels, meta, _ = check_psf_file(os.path.join(d, "psf.tif"), os.path.join(d, "c.json"), 7, 1)
        assert meta["zernike_waves"][7] == 0.05
        assert len({k.shape for k in kernels}) > 1


def run(args, **kw):
    return subprocess.run([SLFM] + args, capture_output=True, text=True, timeout=120, **kw)


def test_cli_writes_psf_and_centroids():
    with tempfile.TemporaryDirectory() as d:
        cfg = os.path.join(d, "small.json")
        with open(cfg, "w") as f:
            json.dump(SMALL_OPTICS, f)
        out, cj = os.path.join(d, "psf.tif"), os.path.join(d, "c.json")
        r = run(["psf", "--config", cfg, "-o", out, "--centroids", cj, "--threads", "2"])
        assert r.returncode == 0, r.stderr
        _, meta, thresholded_com = check_psf_file(out, cj, 7, 1)
        # Without a threshold the kernels hold all the light on the grid, so their centres of mass (numpy)
        # are the centroid table (C, from the light-field images' moments); the default threshold leaves
        # the table unchanged and moves the kernels' own centres of mass.
        r = run(["psf", "--config", cfg, "-o", out, "--centroids", cj, "--threshold", "0", "--quiet"])
        assert r.returncode == 0, r.stderr
        _, meta0, com0 = check_psf_file(out, cj, 7, 1)
        np.testing.assert_allclose(meta0["centroid_px"], com0, atol=2e-4)
        np.testing.assert_allclose(meta["centroid_px"], meta0["centroid_px"], atol=1e-6)
        assert np.abs(thresholded_com - com0).max() > 1e-3
        r = run(["psf", "--config", cfg, "-o", out, "--centroids", cj, "--all-views", "--quiet"])
        assert r.returncode == 0, r.stderr
        kernels, meta, _ = check_psf_file(out, cj, 7, 7)
        assert meta["nviews"] == 49
        # All views: every photon of every source position is somewhere (up to far tails and the threshold).
        flux = sum(kernels[a * meta["ndepths"] + 1].sum(dtype=np.float64) for a in range(49))
        assert 0.9 * 49 < flux <= 49


def one_line_error(r, *needles):
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert lines and lines[0].startswith("slfm psf"), r.stderr
    for n in needles:
        assert n in lines[0], (n, r.stderr)


def test_cli_errors():
    with tempfile.TemporaryDirectory() as d:
        out = os.path.join(d, "psf.tif")
        r = run(["psf", "--preset", "test", "-o", out, "--bogus"])
        assert r.returncode == 2
        one_line_error(r, "--bogus")
        r = run(["psf", "--preset", "test"])
        assert r.returncode == 2
        one_line_error(r, "-o")
        r = run(["psf", "--preset", "nope", "-o", out])
        assert r.returncode == 1
        one_line_error(r, "nope")
        r = run(["psf", "--preset", "test", "-o", out, "--threads", "-1"])
        assert r.returncode == 2
        one_line_error(r, "--threads")
        r = run(["psf", "--preset", "test", "-o", out, "--threads", "2x"])
        assert r.returncode == 2
        one_line_error(r, "--threads")
        bad = os.path.join(d, "bad.json")
        with open(bad, "w") as f:
            json.dump(dict(SMALL_OPTICS, na=1.6), f)
        r = run(["psf", "--config", bad, "-o", out])
        assert r.returncode == 1
        one_line_error(r, "bad.json", "na 1.6")
        with open(bad, "w") as f:
            json.dump(dict(SMALL_OPTICS, oversampling=1, mla_focal_um=300), f)
        r = run(["psf", "--config", bad, "-o", out])
        assert r.returncode == 1
        one_line_error(r, "oversampling")
        with open(bad, "w") as f:
            json.dump(dict(SMALL_OPTICS, nnum=8), f)
        r = run(["psf", "--config", bad, "-o", out])
        one_line_error(r, "bad.json", "nnum")
        r = run(["psf", "--config", os.path.join(d, "missing.json"), "-o", out])
        assert r.returncode == 1
        one_line_error(r, "missing.json")
        r = run(["psf", "--preset", "test", "-o", os.path.join(d, "no", "such", "dir", "psf.tif"), "--quiet",
                 "--view-radius", "0"])
        assert r.returncode == 1
        one_line_error(r, "psf.tif")
        assert not os.path.exists(out)


def debye_numpy(na, n, lam, z, r, nt=300, nphi=96):
    """U(r, z) = (1/N) (1/2pi) int int sqrt(cos t) sin t exp(i k z cos t) exp(i k r sin t cos phi) dt dphi."""
    k = 2 * np.pi * n / lam
    alpha = np.arcsin(na / n)
    x, w = np.polynomial.legendre.leggauss(nt)
    t = alpha * (x + 1) / 2
    w = w * alpha / 2
    phi = 2 * np.pi * np.arange(nphi) / nphi
    amp = w * np.sqrt(np.cos(t)) * np.sin(t) * np.exp(1j * k * z * np.cos(t))
    norm = 2 / 3 * (1 - np.cos(alpha) ** 1.5)
    out = np.empty(len(r), complex)
    for i, rr in enumerate(r):
        plane = np.exp(1j * k * rr * np.sin(t)[:, None] * np.cos(phi)[None, :]).mean(axis=1)
        out[i] = (amp * plane).sum() / norm
    return out


def c_profile(na, n, lam, z, rmax, count):
    r = subprocess.run([DEBYE_TOOL, "profile", str(na), str(n), str(lam), str(z), str(rmax), str(count)],
                       capture_output=True, text=True, check=True)
    a = np.loadtxt(r.stdout.splitlines())
    return a[:, 0], a[:, 1] + 1j * a[:, 2]


def fwhm(r, intensity):
    half = intensity[0] / 2
    i = np.argmax(intensity < half)
    # linear interpolation of the crossing
    x0, x1, y0, y1 = r[i - 1], r[i], intensity[i - 1], intensity[i]
    return 2 * (x0 + (half - y0) * (x1 - x0) / (y1 - y0))


def test_high_na_debye_matches_numpy():
    na, n, lam = 1.4, 1.515, 0.525
    for z in (0.0, 0.8, -1.7):
        r, u = c_profile(na, n, lam, z, 2.0, 81)
        ref = debye_numpy(na, n, lam, z, r)
        assert np.abs(u - ref).max() < 1e-6, (z, np.abs(u - ref).max())
    # In-focus intensity FWHM: the C field on a fine radial grid against numpy's.
    r, u = c_profile(na, n, lam, 0.0, 0.4, 401)
    f_c = fwhm(r, np.abs(u) ** 2)
    ref = debye_numpy(na, n, lam, 0.0, r)
    f_np = fwhm(r, np.abs(ref) ** 2)
    assert abs(f_c / f_np - 1) < 1e-4
    # High NA narrows the spot below the low-NA Airy 0.5145 lambda/NA only slightly in scalar theory:
    # the aplanatic edge weighting makes it 0.48-0.50 lambda/NA (printed for the record).
    ratio = f_c / (lam / na)
    print(f"in-focus FWHM {f_c * 1000:.1f} nm = {ratio:.4f} lambda/NA")
    assert 0.45 < ratio < 0.5145
