"""slfm's PSNR, SSIM (2D, 3D, 2D per plane) and MS-SSIM against scikit-image 0.19 and an independent numpy
MS-SSIM of the same definition (docs/metrics.md), on random and structured data and at the extremes."""
import json
import os
import subprocess
import tempfile

import numpy as np
import pytest
import tifffile
from scipy import ndimage
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

TOOL = os.environ["SLFM_TEST_METRICS_TOOL"]
TOL = 1e-6  # the issue asks 1e-4; the implementations agree far more closely


def run_tool(x, y, window="auto", data_range=0.0):
    with tempfile.TemporaryDirectory() as d:
        px, py = os.path.join(d, "x.tif"), os.path.join(d, "y.tif")
        tifffile.imwrite(px, np.asarray(x, np.float32), photometric="minisblack")
        tifffile.imwrite(py, np.asarray(y, np.float32), photometric="minisblack")
        out = subprocess.run([TOOL, "metrics", px, py, window, repr(float(data_range))],
                             capture_output=True, text=True)
        return out


def metrics(x, y, window="auto", data_range=0.0):
    out = run_tool(x, y, window, data_range)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def sk_ssim(x, y, r):
    return structural_similarity(np.float64(x), np.float64(y), gaussian_weights=True, sigma=1.5,
                                 use_sample_covariance=False, data_range=r)


# ---- the independent numpy definition ----

def _weights():
    k = np.arange(-5, 6, dtype=np.float64)
    w = np.exp(-0.5 * k * k / 1.5 ** 2)
    return w / w.sum()


def np_ssim_cs(x, y, r, axes):
    """Mean SSIM and cs over the valid region, the Gaussian window along `axes`."""
    x = np.float64(x)
    y = np.float64(y)
    w = _weights()

    def filt(a):
        for ax in axes:
            a = ndimage.correlate1d(a, w, axis=ax, mode="reflect")
        return a

    ux, uy = filt(x), filt(y)
    vx = filt(x * x) - ux * ux
    vy = filt(y * y) - uy * uy
    vxy = filt(x * y) - ux * uy
    c1, c2 = (0.01 * r) ** 2, (0.03 * r) ** 2
    cs = (2 * vxy + c2) / (vx + vy + c2)
    s = (2 * ux * uy + c1) / (ux * ux + uy * uy + c1) * cs
    crop = tuple(slice(5, -5) if ax in axes else slice(None) for ax in range(x.ndim))
    return s[crop].mean(), cs[crop].mean()


def np_pool(a, pool_z):
    d, h, w = a.shape
    pz = 2 if pool_z else 1
    a = a[: d // pz * pz, : h // 2 * 2, : w // 2 * 2]
    return a.reshape(d // pz, pz, h // 2, 2, w // 2, 2).mean(axis=(1, 3, 5))


def np_ms_ssim(x, y, r, dims):
    x = np.float64(x)
    y = np.float64(y)
    axes = (0, 1, 2) if dims == 3 else (1, 2)
    shapes = [x.shape]
    while len(shapes) < 5 and shapes[-1][1] // 2 >= 11 and shapes[-1][2] // 2 >= 11:
        d, h, w = shapes[-1]
        shapes.append((d // 2 if dims == 3 and d // 2 >= 11 else d, h // 2, w // 2))
    m = len(shapes)
    wts = np.exp(-0.5 * (np.arange(1, m + 1) - 3.0) ** 2)
    wts /= wts.sum()
    result = 1.0
    per_scale = []
    for s in range(m):
        if s:
            pool_z = shapes[s][0] < shapes[s - 1][0]
            x, y = np_pool(x, pool_z), np_pool(y, pool_z)
            assert x.shape == shapes[s]
        ssim, cs = np_ssim_cs(x, y, r, axes)
        per_scale.append((ssim, cs))
        term = cs if s + 1 < m else ssim
        result *= max(term, 0.0) ** wts[s]
    return result, m, shapes, per_scale


# ---- data ----

def structured(shape, seed):
    """A smooth 'sample' and a blurred, noisy 'reconstruction' of it."""
    rng = np.random.default_rng(seed)
    gt = ndimage.gaussian_filter(rng.random(shape), 2.0)
    gt = (gt - gt.min()) / (gt.max() - gt.min()) * 400 + 10
    rec = ndimage.gaussian_filter(gt, 1.0) + rng.normal(0, 15, shape)
    return gt.astype(np.float32), rec.astype(np.float32)


def random_pair(shape, seed, scale=100.0, noise=0.2):
    rng = np.random.default_rng(seed)
    x = rng.random(shape) * scale
    y = x + rng.normal(0, noise * scale, shape)
    return x.astype(np.float32), y.astype(np.float32)


def check_against_references(x, y, window="auto"):
    r = metrics(x, y, window)
    xd, yd = np.float64(x), np.float64(y)
    rng_ = float(xd.max())
    assert r["data_range"] == pytest.approx(rng_, rel=1e-12)
    assert r["psnr"] == pytest.approx(peak_signal_noise_ratio(xd, yd, data_range=rng_), rel=1e-9, abs=1e-9)
    assert r["rmse"] == pytest.approx(np.sqrt(np.mean((xd - yd) ** 2)), rel=1e-9, abs=1e-12)
    d = x.shape[0]
    dims = 3 if (window == "3d" or (window == "auto" and d >= 11)) else 2
    assert r["window_dims"] == dims
    if dims == 3:
        expect = sk_ssim(x, y, rng_)
    else:
        expect = np.mean([sk_ssim(x[k], y[k], rng_) for k in range(d)])
    assert abs(r["ssim"] - expect) < TOL, (r["ssim"], expect)
    ref_ssim, ref_cs = np_ssim_cs(x, y, rng_, (0, 1, 2) if dims == 3 else (1, 2))
    assert abs(ref_ssim - expect) < 1e-9  # the numpy definition is skimage's SSIM
    assert abs(r["cs"] - ref_cs) < TOL
    ms, m, shapes, per_scale = np_ms_ssim(x, y, rng_, dims)
    assert r["scales"] == m
    assert [tuple(s) for s in r["scale_shapes"]] == shapes
    for s in range(m):
        assert abs(r["scale_cs"][s] - per_scale[s][1]) < TOL
    assert abs(r["ms_ssim"] - ms) < TOL, (r["ms_ssim"], ms)  # pooled scales: float32 in C, float64 here
    return r


def test_2d_random():
    x, y = random_pair((1, 96, 120), 1)
    r = check_against_references(x, y)
    assert r["scales"] == 4  # 96 -> 48 -> 24 -> 12; a fifth scale would be 6 rows


def test_2d_structured_five_scales():
    x, y = structured((1, 200, 190), 2)
    r = check_against_references(x, y)
    assert r["scales"] == 5
    assert 0.3 < r["ms_ssim"] < 1


def test_3d_random():
    x, y = random_pair((16, 48, 40), 3)
    check_against_references(x, y)


def test_3d_structured_pyramid():
    x, y = structured((24, 180, 176), 4)
    r = check_against_references(x, y)
    assert r["scales"] == 5
    assert [s[0] for s in r["scale_shapes"]] == [24, 12, 12, 12, 12]


def test_thin_volume_is_per_plane_2d():
    x, y = structured((9, 64, 64), 5)
    r = check_against_references(x, y)
    assert r["window_dims"] == 2


def test_forced_2d_window_on_a_thick_volume():
    x, y = random_pair((12, 40, 40), 6)
    check_against_references(x, y, "2d")


def test_constant_images():
    x = np.full((1, 32, 32), 5.0, np.float32)
    y = np.full((1, 32, 32), 3.0, np.float32)
    r = check_against_references(x, y)
    # Analytic: zero variances leave the luminance term (2*15 + C1) / (25 + 9 + C1), C1 = (0.05)^2.
    c1 = (0.01 * 5) ** 2
    assert r["ssim"] == pytest.approx((30 + c1) / (34 + c1), abs=1e-12)
    same = metrics(x, x)
    assert same["ssim"] == pytest.approx(1.0, abs=1e-12)
    assert same["ms_ssim"] == pytest.approx(1.0, abs=1e-12)
    assert same["psnr"] == pytest.approx(144.49439791871097)  # the documented cap


def test_single_hot_pixel():
    x = np.zeros((1, 40, 40), np.float32)
    x[0, 20, 17] = 1000
    y = np.zeros_like(x)
    y[0, 21, 17] = 900
    check_against_references(x, y)
    rng = np.random.default_rng(7)
    y2 = (x + rng.normal(0, 1, x.shape)).astype(np.float32)
    check_against_references(x, y2)


def test_very_large_values():
    x, y = structured((12, 40, 44), 8)
    check_against_references(x * np.float32(2500) + np.float32(1e6), y * np.float32(2500) + np.float32(1e6))
    xr, yr = random_pair((1, 64, 64), 9, scale=1e6)
    check_against_references(xr, yr)


def test_tiny_values():
    x, y = structured((12, 40, 44), 10)
    check_against_references(x * np.float32(1e-8), y * np.float32(1e-8))
    xr, yr = random_pair((1, 64, 64), 11, scale=1e-6)
    check_against_references(xr, yr)


def test_explicit_data_range():
    x, y = random_pair((1, 48, 48), 12)
    r = metrics(x, y, "auto", 255.0)
    assert r["data_range"] == 255.0
    assert abs(r["ssim"] - sk_ssim(x[0], y[0], 255.0)) < TOL
    assert r["psnr"] == pytest.approx(peak_signal_noise_ratio(np.float64(x), np.float64(y), data_range=255.0))


def test_bad_inputs_fail_clearly():
    x, y = random_pair((1, 32, 32), 13)
    bad = y.copy()
    bad[0, 4, 6] = np.nan
    out = run_tool(x, bad)
    assert out.returncode == 1 and "non-finite" in out.stderr and "index 134" in out.stderr  # 4 * 32 + 6
    out = run_tool(x, y[:, :, :31])
    assert out.returncode == 1 and "shapes differ" in out.stderr
    out = run_tool(np.zeros_like(x), y)
    assert out.returncode == 1 and "positive peak" in out.stderr
    out = run_tool(x[:, :10, :], y[:, :10, :])
    assert out.returncode == 1 and "smaller than the 11-voxel" in out.stderr
