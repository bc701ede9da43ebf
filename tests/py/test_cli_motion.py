"""slfm motion and slfm train-twnet end to end: the classic algorithm and TW-Net on a TIFF light field
against the PyTorch reference pipeline (tests/py/twnet_torch.py), the error messages, and a tiny training
run whose model torch can load, with its CSV log and an exact resume."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import tifffile
import torch

sys.path.insert(0, os.path.dirname(__file__))
import twnet_torch as tt  # noqa: E402

SLFM = os.environ["SLFM_BIN"]


def slfm(*args, check=True):
    p = subprocess.run([SLFM, *map(str, args)], capture_output=True, text=True)
    if check and p.returncode != 0:
        raise AssertionError(f"slfm {' '.join(map(str, args))}: {p.returncode}\n{p.stderr}")
    return p


def moving_views(n, h, w, seed):
    rng = np.random.default_rng(seed)
    H, W = 3 * h, 3 * w
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    out = np.empty((n, H, W), np.float32)
    for v in range(n):
        centres = rng.uniform(0, 1, (8, 2)) * [H, W]
        view = np.zeros((H, W))
        for t, k in enumerate(tt.ORDER):
            i, j = divmod(k, 3)
            img = np.full((H, W), 100.0)
            for cy, cx in centres:
                img += 300 * np.exp(-((yy - cy - 0.7 * (t - 4)) ** 2 + (xx - cx) ** 2) / 8.0)
            view[i::3, j::3] = img[i::3, j::3]
        out[v] = view + rng.normal(0, 2, view.shape)
    return out


def reference_twnet(model, view):
    """The stage as recon/motion.c runs it, in torch: normalise, network, fusion on the raw view."""
    lo, hi = tt.view_range(view)
    scale = tt.range_scale(lo, hi)
    v = torch.from_numpy(view)
    phases = torch.from_numpy(np.maximum((tt.split_phases(v).numpy().astype(np.float64) - float(lo)) * scale, 0)
                              .astype(np.float32))
    with torch.no_grad():
        r = model(phases[None])[0, 0]
    return tt.tw_fuse(v, tt.shift_cubic(v), r).numpy(), r.numpy()


def test_classic_matches_torch(tmp_path):
    views = moving_views(3, 16, 19, seed=1)
    tifffile.imwrite(tmp_path / "v.tif", views, photometric="minisblack")
    slfm("motion", "--method", "tw", "--r", "0.35", tmp_path / "v.tif", "-o", tmp_path / "c.tif", "--r-map",
         tmp_path / "r.tif")
    got = tifffile.imread(tmp_path / "c.tif")
    for k in range(3):
        v = torch.from_numpy(views[k])
        ref = tt.tw_fuse(v, tt.shift_cubic(v), torch.tensor(0.35)).numpy()
        np.testing.assert_allclose(got[k], ref, rtol=1e-5, atol=1e-3)
    assert np.all(tifffile.imread(tmp_path / "r.tif") == np.float32(0.35))
    desc = json.loads(tifffile.TiffFile(tmp_path / "c.tif").pages[0].description)
    assert desc["motion"]["method"] == "tw" and desc["motion"]["order"] == tt.ORDER


def test_twnet_matches_torch(tmp_path):
    torch.manual_seed(4)
    m = tt.TWNet().eval()
    with torch.no_grad():
        m.tail.bias.fill_(1.0)
    tt.st_save(tmp_path / "m.safetensors", m.state_arrays(), {"network": "twnet"})
    views = moving_views(2, 17, 16, seed=2)
    tifffile.imwrite(tmp_path / "v.tif", views, photometric="minisblack")
    slfm("motion", "--model", tmp_path / "m.safetensors", tmp_path / "v.tif", "-o", tmp_path / "c.tif", "--r-map",
         tmp_path / "r.tif")
    got, r_got = tifffile.imread(tmp_path / "c.tif"), tifffile.imread(tmp_path / "r.tif")
    for k in range(2):
        ref, r = reference_twnet(m, views[k])
        np.testing.assert_allclose(r_got[k], r, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(got[k], ref, rtol=1e-4, atol=1e-2)


def test_errors(tmp_path):
    views = moving_views(1, 6, 6, seed=3)
    tifffile.imwrite(tmp_path / "v.tif", views, photometric="minisblack")
    p = slfm("motion", "--method", "twnet", tmp_path / "v.tif", "-o", tmp_path / "c.tif", check=False)
    assert p.returncode == 2 and "--model" in p.stderr
    p = slfm("motion", "--model", tmp_path / "missing.safetensors", tmp_path / "v.tif", "-o", tmp_path / "c.tif",
             check=False)
    assert p.returncode == 1 and "missing.safetensors" in p.stderr
    p = slfm("motion", "--r", "1.5", tmp_path / "v.tif", "-o", tmp_path / "c.tif", check=False)
    assert p.returncode == 1 and "1.5" in p.stderr
    p = slfm("motion", "--order", "0,1,2,3,4,5,6,7,7", tmp_path / "v.tif", "-o", tmp_path / "c.tif", check=False)
    assert p.returncode == 1 and "phase 7" in p.stderr
    tifffile.imwrite(tmp_path / "odd.tif", np.zeros((2, 10, 12), np.float32), photometric="minisblack")
    p = slfm("motion", tmp_path / "odd.tif", "-o", tmp_path / "c.tif", check=False)
    assert p.returncode == 1 and "10x12" in p.stderr
    assert not (tmp_path / "c.tif").exists()


def test_train_twnet_and_resume(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    for i in range(2):
        tifffile.imwrite(data / f"lf{i}.tif", moving_views(1, 24, 24, seed=10 + i)[0])
    common = ["--crop", "16", "--batch", "2", "--seed", "3", "--checkpoint-every", "2", data]
    slfm("train-twnet", "--steps", "4", *common, "-o", tmp_path / "a.safetensors")
    slfm("train-twnet", "--steps", "2", *common, "-o", tmp_path / "b.safetensors")
    slfm("train-twnet", "--steps", "4", "--resume", tmp_path / "b.safetensors.ckpt", data, "-o",
         tmp_path / "b.safetensors")
    a, meta = tt.st_load(tmp_path / "a.safetensors")
    b, _ = tt.st_load(tmp_path / "b.safetensors")
    assert meta["network"] == "twnet" and meta["training_steps"] == "4"
    model = tt.TWNet()
    model.load_arrays(a)  # every name and shape is PyTorch's
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    rows = open(tmp_path / "b.safetensors.csv").read().strip().splitlines()
    assert rows[0].startswith("step,loss") and [r.split(",")[0] for r in rows[1:]] == ["1", "2", "3", "4"]
    p = slfm("train-twnet", "--resume", tmp_path / "b.safetensors.ckpt", "--crop", "32", data, "-o",
             tmp_path / "c.safetensors", check=False)
    assert p.returncode == 2


def test_train_twnet_still_views(tmp_path):
    """A stored view whose simulator metadata records no motion is known still (its target is the raw
    view); one with motion, or without metadata, is not. The rule is recorded in the model."""
    data = tmp_path / "data"
    data.mkdir()
    still = {"motion": {"frames": [{"t": t, "peak_px": 0.0, "rigid_px": [0.0, -0.0]} for t in range(9)]}}
    moved = {"motion": {"frames": [{"t": t, "peak_px": 0.0, "rigid_px": [0.5 * (t - 4), 0.0]} for t in range(9)]}}
    for i, meta in enumerate([still, moved, None]):
        tifffile.imwrite(data / f"v{i}.tif", moving_views(1, 16, 16, seed=20 + i)[0],
                         description=json.dumps(meta) if meta else None)
    p = slfm("train-twnet", "--steps", "2", "--crop", "16", "--batch", "2", "--still-fraction", "0.5", data,
             "-o", tmp_path / "m.safetensors")
    assert "3 views (1 known still)" in p.stderr
    _, meta = tt.st_load(tmp_path / "m.safetensors")
    cfg = json.loads(meta["training_config"])
    assert cfg["still_target_input"] is True and cfg["still_fraction"] == 0.5 and cfg["substitute_r"] == -1
    p = slfm("train-twnet", "--steps", "1", "--crop", "16", "--still-views", "never", data, "-o",
             tmp_path / "x.safetensors", check=False)
    assert p.returncode == 2 and "--still-views" in p.stderr
    p = slfm("train-twnet", "--steps", "1", "--crop", "16", "--substitute-r", "1.5", data, "-o",
             tmp_path / "x.safetensors", check=False)
    assert p.returncode != 0 and "substitute r" in p.stderr
