"""`slfm metrics`: one JSON object whose numbers match scikit-image; bead FWHM from the files' voxel sizes;
shape mismatches, crops and bad options handled with clear messages."""
import json
import math
import os
import subprocess
import tempfile

import numpy as np
import pytest
import tifffile
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

SLFM = os.environ["SLFM_BIN"]
TOOL = os.environ["SLFM_TEST_METRICS_TOOL"]
FWHM = 2 * math.sqrt(2 * math.log(2))


def slfm_metrics(*args):
    return subprocess.run([SLFM, "metrics", *args], capture_output=True, text=True)


def beads_volume(shape=(32, 96, 96), sxy=1.4, sz=2.2, seed=0):
    rng = np.random.default_rng(seed)
    z, y, x = np.meshgrid(*[np.arange(n, dtype=np.float64) for n in shape], indexing="ij")
    vol = np.full(shape, 10.0)
    for cy in (24, 70):
        for cx in (25, 71):
            cz = 16 + rng.uniform(-1, 1)
            vol += 800 * np.exp(-((x - cx - rng.uniform(-.5, .5)) ** 2 + (y - cy - rng.uniform(-.5, .5)) ** 2)
                                / (2 * sxy ** 2) - (z - cz) ** 2 / (2 * sz ** 2))
    return (vol + rng.normal(0, 4, shape)).astype(np.float32)


def write_ome(d, name, data, voxel):
    src = os.path.join(d, "src_" + name)
    tifffile.imwrite(src, data, photometric="minisblack")
    out = os.path.join(d, name)
    subprocess.run([TOOL, "write-volume", src, out, "ome", "f32", *map(repr, voxel), "0",
                    '{"method": "test"}'], check=True)
    return out


def test_json_matches_skimage_and_beads():
    gt = beads_volume()
    rng = np.random.default_rng(1)
    rec = (gt + rng.normal(0, 20, gt.shape)).astype(np.float32)
    with tempfile.TemporaryDirectory() as d:
        g = write_ome(d, "gt.ome.tif", gt, (0.1221, 0.1221, 0.2))
        v = write_ome(d, "vol.ome.tif", rec, (0.1221, 0.1221, 0.2))
        r = slfm_metrics("--reference", g, v, "--beads")
        assert r.returncode == 0, r.stderr
        lines = r.stdout.strip().splitlines()
        assert len(lines) == 1
        out = json.loads(lines[0])
    x, y = np.float64(gt), np.float64(rec)
    rng_ = x.max()
    assert out["psnr"] == pytest.approx(peak_signal_noise_ratio(x, y, data_range=rng_), rel=1e-8)
    assert out["rmse"] == pytest.approx(np.sqrt(np.mean((x - y) ** 2)), rel=1e-8)
    ssim = structural_similarity(x, y, gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
                                 data_range=rng_)
    assert abs(out["ssim"] - ssim) < 1e-6
    assert out["ssim_window"] == "3d" and 0 < out["ms_ssim"] <= 1
    assert out["shape"] == [32, 96, 96]
    assert out["voxel_um"] == pytest.approx([0.1221, 0.1221, 0.2])
    assert out["voxel_source"] == "volume"
    assert out["beads"] == 4
    assert out["fwhm_lateral_um"] == pytest.approx(FWHM * 1.4 * 0.1221, rel=0.04)
    assert out["fwhm_axial_um"] == pytest.approx(FWHM * 2.2 * 0.2, rel=0.04)


def test_plain_tiff_needs_voxel_option_for_beads():
    gt = beads_volume()
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "gt.tif")
        tifffile.imwrite(p, gt, photometric="minisblack")
        r = slfm_metrics("--reference", p, p, "--beads")
        assert r.returncode == 1 and "pass --voxel-um" in r.stderr
        r = slfm_metrics("--reference", p, p, "--beads", "--voxel-um", "0.2,0.2,0.5")
        assert r.returncode == 0, r.stderr
        out = json.loads(r.stdout)
        assert out["ssim"] == pytest.approx(1.0, abs=1e-12) and out["rmse"] == 0
        assert out["voxel_source"] == "option"
        assert out["fwhm_lateral_um"] == pytest.approx(FWHM * 1.4 * 0.2, rel=0.04)
        assert out["fwhm_axial_um"] == pytest.approx(FWHM * 2.2 * 0.5, rel=0.04)
        for bad in ("0.2,0.2", "0.2,0,0.5", "a,b,c", "0.2,0.2,0.5,1"):
            r = slfm_metrics("--reference", p, p, "--voxel-um", bad)
            assert r.returncode == 1 and "--voxel-um" in r.stderr


def test_shape_mismatch_and_center_crop():
    rng = np.random.default_rng(2)
    big = rng.random((30, 60, 64)).astype(np.float32)
    small = big[5:25, 4:56, 6:58].copy()  # 20 x 52 x 52, centred
    with tempfile.TemporaryDirectory() as d:
        pb, ps = os.path.join(d, "big.tif"), os.path.join(d, "small.tif")
        tifffile.imwrite(pb, big, photometric="minisblack")
        tifffile.imwrite(ps, small, photometric="minisblack")
        r = slfm_metrics("--reference", pb, ps)
        assert r.returncode == 1
        assert "shapes differ: 30x60x64 vs 20x52x52" in r.stderr and "--crop center" in r.stderr
        r = slfm_metrics("--reference", pb, ps, "--crop", "center")
        assert r.returncode == 0, r.stderr
        out = json.loads(r.stdout)
        assert out["shape"] == [20, 52, 52]
        assert out["reference_shape"] == [30, 60, 64] and out["volume_shape"] == [20, 52, 52]
        assert out["rmse"] == 0 and out["ssim"] == pytest.approx(1.0, abs=1e-12)
        odd = big[:, :, :63]
        tifffile.imwrite(ps, odd[5:25], photometric="minisblack")
        r = slfm_metrics("--reference", pb, ps, "--crop", "center")
        assert r.returncode == 1 and "odd" in r.stderr


def test_bad_input_and_usage():
    rng = np.random.default_rng(3)
    a = rng.random((12, 24, 24)).astype(np.float32)
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "a.tif")
        tifffile.imwrite(p, a, photometric="minisblack")
        n = os.path.join(d, "nan.tif")
        b = a.copy()
        b[3, 4, 5] = np.nan
        tifffile.imwrite(n, b, photometric="minisblack")
        r = slfm_metrics("--reference", p, n)
        assert r.returncode == 1 and "nan.tif" in r.stderr and "(z 3, y 4, x 5)" in r.stderr
        r = slfm_metrics("--reference", p, os.path.join(d, "missing.tif"))
        assert r.returncode == 1 and "missing.tif" in r.stderr
        assert slfm_metrics(p).returncode == 2  # no --reference
        assert slfm_metrics("--reference", p, p, "--ssim-window", "4d").returncode == 2
        assert slfm_metrics("--reference", p, p, "--bogus").returncode == 2
        r = slfm_metrics("--reference", p, p, "--ssim-window", "2d")
        assert r.returncode == 0 and json.loads(r.stdout)["ssim_window"] == "2d"
        z = os.path.join(d, "zero.tif")
        tifffile.imwrite(z, np.zeros_like(a), photometric="minisblack")
        r = slfm_metrics("--reference", z, p)
        assert r.returncode == 1 and "data range" in r.stderr
        r = slfm_metrics("--reference", z, p, "--data-range", "1")
        assert r.returncode == 0 and math.isfinite(json.loads(r.stdout)["psnr"])


def test_information_content_and_throughput():
    gt = beads_volume()
    with tempfile.TemporaryDirectory() as d:
        g = write_ome(d, "gt.ome.tif", gt, (0.1221, 0.1221, 0.2))
        r = slfm_metrics("--reference", g, g, "--info-blocks", "1", "--seconds", "0.25")
        assert r.returncode == 0, r.stderr
        out = json.loads(r.stdout)
        assert out["beads"] == 4  # --info-blocks implies --beads
        (block,) = out["information_blocks"]
        assert block == {"z_first": 0, "z_count": 32, "beads": 4, "r_xy_um": pytest.approx(out["fwhm_lateral_um"]),
                         "r_z_um": pytest.approx(out["fwhm_axial_um"])}
        dx, dy, dz = 96 * 0.1221, 96 * 0.1221, 32 * 0.2
        expect = 16 * dx * dy * dz / (block["r_xy_um"] ** 2 * block["r_z_um"])
        assert out["information_content"] == pytest.approx(expect, rel=1e-9)
        assert out["information_per_second"] == pytest.approx(4 * expect, rel=1e-9)
        assert slfm_metrics("--reference", g, g, "--info-blocks", "0").returncode == 2
        assert slfm_metrics("--reference", g, g, "--seconds", "1").returncode == 2
