"""tools/volume_spectrum.py: the truth against itself gives ratio 1 in every band; a laterally blurred copy
loses its high bands in proportion to the Gaussian's transfer function (checked analytically with
scipy-free sums); an axially shifted copy lowers the axial profile's correlation."""
import os
import subprocess
import sys

import numpy as np
import pytest
import tifffile

ROOT = os.environ["SLFM_SOURCE_ROOT"]
sys.path.insert(0, os.path.join(ROOT, "tools"))
import volume_spectrum as vs  # noqa: E402


def test_identity_and_blur(tmp_path):
    rng = np.random.default_rng(3)
    t = rng.random((6, 64, 64))
    assert vs.band_power_ratios(t, t) == pytest.approx([1] * len(vs.BANDS))
    # Blur laterally by a Gaussian in Fourier space: power falls by exp(-(2 pi f s)^2) per frequency.
    s = 2.0
    fr2 = np.fft.fftfreq(64)[:, None] ** 2 + np.fft.fftfreq(64)[None, :] ** 2
    g = np.exp(-2 * (np.pi * s) ** 2 * fr2)
    b = np.real(np.fft.ifft2(np.fft.fft2(t) * g))
    r = vs.band_power_ratios(b, t)
    assert all(r[i] > r[i + 1] for i in range(len(r) - 1))
    pt = (np.abs(np.fft.fft2(t)) ** 2).sum(axis=0)
    fr = np.sqrt(fr2)
    for (lo, hi), got in zip(vs.BANDS, r):
        m = (fr >= lo) & (fr < hi)
        assert got == pytest.approx((pt[m] * g[m] ** 2).sum() / pt[m].sum(), rel=1e-6)


def test_depth_and_cli(tmp_path):
    t = np.zeros((20, 16, 16))
    t[5:8] = 1
    shares, corr = vs.depth_report(t, t)
    assert corr == pytest.approx(1) and shares == [0] * 5
    moved = np.roll(t, 8, axis=0)
    shares, corr = vs.depth_report(moved, t)
    assert corr < 0 and sum(shares) == pytest.approx(1)
    tifffile.imwrite(tmp_path / "t.tif", t.astype(np.float32))
    tifffile.imwrite(tmp_path / "m.tif", moved.astype(np.float32))
    tifffile.imwrite(tmp_path / "bad.tif", t[:, :8].astype(np.float32))
    tool = os.path.join(ROOT, "tools", "volume_spectrum.py")
    r = subprocess.run([sys.executable, tool, tmp_path / "t.tif", tmp_path / "m.tif", "--json", tmp_path / "o.json"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "axial profile r" in r.stdout and (tmp_path / "o.json").exists()
    r = subprocess.run([sys.executable, tool, tmp_path / "t.tif", tmp_path / "bad.tif"], capture_output=True, text=True)
    assert r.returncode != 0 and "bad.tif" in r.stderr and "shape" in r.stderr
