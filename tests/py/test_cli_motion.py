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


def moving_views(n, h, w, seed, still=False, drift=0.7):
    """n views of 3h x 3w: blobs (sigma 2 px) drifting `drift` px per exposure in y, noise of sigma 2. still:
    the same blobs at the central time, noise-free (the truth of the same seed)."""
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
                img += 300 * np.exp(-((yy - cy - (0 if still else drift * (t - 4))) ** 2 + (xx - cx) ** 2) / 8.0)
            view[i::3, j::3] = img[i::3, j::3]
        noise = rng.normal(0, 2, view.shape)
        out[v] = view if still else view + noise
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


def random_model(tmp_path, seed, tail_bias):
    """A TW-Net with PyTorch's initialisation from seed and the tail bias given, saved as tmp_path/m.safetensors."""
    torch.manual_seed(seed)
    m = tt.TWNet().eval()
    with torch.no_grad():
        m.tail.bias.fill_(tail_bias)
    tt.st_save(tmp_path / "m.safetensors", m.state_arrays(), {"network": "twnet"})
    return m


def test_twnet_matches_torch(tmp_path):
    m = random_model(tmp_path, 4, 1.0)
    views = moving_views(2, 17, 16, seed=2)
    tifffile.imwrite(tmp_path / "v.tif", views, photometric="minisblack")
    slfm("motion", "--model", tmp_path / "m.safetensors", tmp_path / "v.tif", "-o", tmp_path / "c.tif", "--r-map",
         tmp_path / "r.tif")
    got, r_got = tifffile.imread(tmp_path / "c.tif"), tifffile.imread(tmp_path / "r.tif")
    for k in range(2):
        ref, r = reference_twnet(m, views[k])
        np.testing.assert_allclose(r_got[k], r, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(got[k], ref, rtol=1e-4, atol=1e-2)


def assert_r_close(got, ref, smooth):
    """The estimator's r is an argmin over a grid of 0.05: where two candidates tie to float precision the C
    (float32 windows) and numpy (float64) may pick neighbours. Allow that on a few pixels, one step each
    (spread over the smoothing window), and nothing else."""
    d = np.abs(np.asarray(got, np.float64) - ref)
    assert (d > 1e-5).mean() < 0.01, (d > 1e-5).mean()
    assert d.max() <= 2 * 0.05 / smooth ** 2 + 1e-5, d.max()


def test_adaptive_matches_reference(tmp_path):
    """--method adaptive: the r map against the numpy estimator (tests/py/twnet_torch.py adaptive_r, written
    from recon/motion_adaptive.h's formulas), the output against the torch fusion with that map; a drifting
    view gets r well below 1, the same blobs held still r near 1."""
    views = moving_views(2, 24, 27, seed=5)
    # Blobs like moving_views' held still construction without the drift: every phase from the t = 4 image.
    rng = np.random.default_rng(6)
    H, W = 72, 81
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    centres = rng.uniform(0, 1, (8, 2)) * [H, W]
    still = np.full((H, W), 100.0)
    for cy, cx in centres:
        still += 300 * np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / 8.0)
    still = (still + rng.normal(0, 2, still.shape)).astype(np.float32)
    allv = np.concatenate([views, still[None]])
    tifffile.imwrite(tmp_path / "v.tif", allv, photometric="minisblack")
    slfm("motion", "--method", "adaptive", tmp_path / "v.tif", "-o", tmp_path / "c.tif", "--r-map", tmp_path / "r.tif")
    got, r_got = tifffile.imread(tmp_path / "c.tif"), tifffile.imread(tmp_path / "r.tif")
    for k in range(3):
        v = torch.from_numpy(allv[k])
        x = tt.shift_cubic(v)
        assert_r_close(r_got[k], tt.adaptive_r(x.numpy()), 1)
        ref = tt.tw_fuse(v, x, torch.from_numpy(r_got[k])).numpy()
        np.testing.assert_allclose(got[k], ref, rtol=1e-4, atol=1e-2)
    assert r_got[0].mean() < 0.6 and r_got[1].mean() < 0.6, (r_got[0].mean(), r_got[1].mean())
    assert r_got[2].mean() > 0.9, r_got[2].mean()
    desc = json.loads(tifffile.TiffFile(tmp_path / "c.tif").pages[0].description)
    assert desc["motion"]["method"] == "adaptive" and desc["motion"]["adaptive_window"] == 91
    # Other parameters reach the estimator.
    slfm("motion", "--method", "adaptive", "--adaptive-window", "15", "--adaptive-kappa", "1", "--adaptive-smooth", "1",
         tmp_path / "v.tif", "-o", tmp_path / "c2.tif", "--r-map", tmp_path / "r2.tif")
    r2 = tifffile.imread(tmp_path / "r2.tif")
    assert_r_close(r2[0], tt.adaptive_r(tt.shift_cubic(torch.from_numpy(allv[0])).numpy(), 15, 1.0, 1), 1)


def test_adaptive_compensation_matches_reference(tmp_path):
    """--adaptive-compensate and --adaptive-blur-weight: r and the compensation against the numpy estimator,
    the output against the torch fusion of X1 - c; compensation lowers the error of drifting views against
    their motion-free truth and raises r; a heavier blur weight raises r further. The drift is 0.2 px per
    exposure (0.8 px at the ends) on blobs of sigma 2 px; at 0.7 px per exposure, where the first-order
    compensation was worse than none (docs/motion.md, "Compensation"), it must not lose to the plain fusion."""
    views = moving_views(2, 24, 27, seed=5, drift=0.2)
    truth = moving_views(2, 24, 27, seed=5, still=True, drift=0.2)
    tifffile.imwrite(tmp_path / "v.tif", views, photometric="minisblack")
    runs = {}
    for name, extra in [("plain", []), ("comp", ["--adaptive-compensate"]),
                        ("heavy", ["--adaptive-compensate", "--adaptive-blur-weight", "4"])]:
        slfm("motion", "--method", "adaptive", *extra, tmp_path / "v.tif", "-o", tmp_path / f"{name}.tif",
             "--r-map", tmp_path / f"{name}-r.tif")
        runs[name] = tifffile.imread(tmp_path / f"{name}.tif"), tifffile.imread(tmp_path / f"{name}-r.tif")
    for name, b in [("comp", 1.0), ("heavy", 4.0)]:
        got, r_got = runs[name]
        for k in range(2):
            v = torch.from_numpy(views[k])
            x = tt.shift_cubic(v)
            r_ref, c_ref = tt.adaptive_r(x.numpy(), compensate=True, blur_weight=b)
            assert_r_close(r_got[k], r_ref, 1)
            ref = tt.tw_fuse(v - torch.from_numpy(c_ref.astype(np.float32)), x, torch.from_numpy(r_got[k])).numpy()
            np.testing.assert_allclose(got[k], ref, rtol=1e-4, atol=1e-2)
    err = {n: float(((runs[n][0] - truth) ** 2).mean()) for n in runs}
    mean_r = {n: float(runs[n][1].mean()) for n in runs}
    assert err["comp"] < 0.95 * err["plain"], err
    assert mean_r["plain"] < mean_r["comp"] < mean_r["heavy"], mean_r
    desc = json.loads(tifffile.TiffFile(tmp_path / "heavy.tif").pages[0].description)
    assert desc["motion"]["compensated"] and desc["motion"]["adaptive_blur_weight"] == 4
    big = moving_views(2, 24, 27, seed=5, drift=0.7)
    big_truth = moving_views(2, 24, 27, seed=5, still=True, drift=0.7)
    tifffile.imwrite(tmp_path / "big.tif", big, photometric="minisblack")
    errs = []
    for extra in [[], ["--adaptive-compensate"]]:
        slfm("motion", "--method", "adaptive", *extra, tmp_path / "big.tif", "-o", tmp_path / "bo.tif")
        errs.append(float(((tifffile.imread(tmp_path / "bo.tif") - big_truth) ** 2).mean()))
    assert errs[1] <= errs[0], errs
    p = slfm("motion", "--method", "adaptive", "--adaptive-blur-weight", "-1", tmp_path / "v.tif", "-o",
             tmp_path / "bad.tif", check=False)
    assert p.returncode == 1 and "blur weight -1" in p.stderr and not (tmp_path / "bad.tif").exists()


def correct_without_fusion(tmp_path, method, extra, name):
    """`slfm motion --method METHOD EXTRA` of tmp_path/v.tif into tmp_path/NAME; a method without fusion reports
    r = 1 at every pixel."""
    slfm("motion", "--method", method, *extra, tmp_path / "v.tif", "-o", tmp_path / name, "--r-map", tmp_path / "r.tif")
    assert (tifffile.imread(tmp_path / "r.tif") == 1).all()
    return tifffile.imread(tmp_path / name)


def test_compensate_method(tmp_path):
    """--method compensate: X1 - c with no fusion, c from the numpy lattice estimator (recon/motion_compensated.h)
    at kappa 5 unless --adaptive-kappa says otherwise; r = 1 everywhere; closer to the motion-free truth than the
    raw views; the options it does not use are refused."""
    views = moving_views(2, 24, 27, seed=6, drift=0.2)
    truth = moving_views(2, 24, 27, seed=6, still=True, drift=0.2)
    tifffile.imwrite(tmp_path / "v.tif", views, photometric="minisblack")
    for extra, window, kappa in [([], 91, 5.0), (["--adaptive-kappa", "1", "--adaptive-window", "31"], 31, 1.0)]:
        got = correct_without_fusion(tmp_path, "compensate", extra, "c.tif")
        for k in range(2):
            x = tt.shift_cubic(torch.from_numpy(views[k])).numpy()
            c_ref = tt.lattice_compensation(x, window, kappa)
            np.testing.assert_allclose(got[k], views[k] - c_ref, rtol=1e-4, atol=1e-2)
        motion = json.loads(tifffile.TiffFile(tmp_path / "c.tif").pages[0].description)["motion"]
        assert motion["method"] == "compensate" and motion["compensated"]
        assert motion["kappa"] == kappa and motion["window"] == window
        if not extra:
            raw, comp = float(((views - truth) ** 2).mean()), float(((got - truth) ** 2).mean())
            assert comp < 0.7 * raw, (raw, comp)
    for bad, what in [(["--r", "0.3"], "does not fuse"), (["--adaptive-smooth", "3"], "adaptive only"),
                      (["--adaptive-compensate"], "adaptive only")]:
        p = slfm("motion", "--method", "compensate", *bad, tmp_path / "v.tif", "-o", tmp_path / "x.tif", check=False)
        assert p.returncode == 2 and what in p.stderr, p.stderr
    assert not (tmp_path / "x.tif").exists()


def test_flow_method(tmp_path):
    """--method flow: the flow-compensated view (recon/motion_flow.h) against the torch reference (grid_sample
    and its autograd adjoint); closer to the motion-free truth than the raw views and than compensate; a still
    view comes back unchanged; its parameters in the metadata; the options it does not use refused."""
    views = moving_views(2, 24, 27, seed=6, drift=0.4)
    truth = moving_views(2, 24, 27, seed=6, still=True, drift=0.4)
    tifffile.imwrite(tmp_path / "v.tif", views, photometric="minisblack")
    for extra, (window, gate, lam, iters) in [([], (61, 400.0, 0.1, 2)),
                                              (["--flow-window", "31", "--flow-gate", "100", "--flow-lambda", "0.5",
                                                "--flow-iterations", "5"], (31, 100.0, 0.5, 5))]:
        got = correct_without_fusion(tmp_path, "flow", extra, "f.tif")
        for k in range(2):
            x = tt.shift_cubic(torch.from_numpy(views[k])).numpy()
            ref, vy, vx = tt.flow_compensation(views[k], x, window, gate, lam, iters)
            assert np.abs(vy).max() > 0.1  # the velocity is not gated away on these views
            np.testing.assert_allclose(got[k], ref, rtol=1e-4, atol=2e-2)
        motion = json.loads(tifffile.TiffFile(tmp_path / "f.tif").pages[0].description)["motion"]
        assert motion["method"] == "flow" and not motion["compensated"]
        assert motion["flow"] == {"window": window, "gate": gate, "lambda": pytest.approx(lam), "iterations": iters}
    # Quality with the defaults, against the raw views and compensation alone (blobs drifting 0.4 px per exposure).
    slfm("motion", "--method", "flow", tmp_path / "v.tif", "-o", tmp_path / "f.tif")
    slfm("motion", "--method", "compensate", tmp_path / "v.tif", "-o", tmp_path / "c.tif")
    mse = {k: float(((tifffile.imread(tmp_path / f) - truth) ** 2).mean()) for k, f in [("flow", "f.tif"),
                                                                                        ("comp", "c.tif")]}
    raw = float(((views - truth) ** 2).mean())
    assert mse["flow"] < 0.6 * mse["comp"] and mse["comp"] < raw, (raw, mse)  # measured 22.5, 41.2, 175
    # Still views with the same noise: almost no velocity survives the gate (measured: none since the gate counts
    # distinct pixels, session 17; before, 2.3 % of the pixels changed, by at most 0.1, the noise's sigma being
    # 2), and the view is not degraded.
    still = (truth + np.random.default_rng(7).normal(0, 2, truth.shape)).astype(np.float32)
    tifffile.imwrite(tmp_path / "s.tif", still, photometric="minisblack")
    slfm("motion", "--method", "flow", tmp_path / "s.tif", "-o", tmp_path / "sf.tif")
    sf = tifffile.imread(tmp_path / "sf.tif")
    assert (sf != still).mean() < 0.05 and np.abs(sf - still).max() < 0.5
    assert ((sf - truth) ** 2).mean() <= 1.01 * ((still - truth) ** 2).mean()
    for bad, what in [(["--r", "0.3"], "does not fuse"), (["--adaptive-window", "31"], "--adaptive-window"),
                      (["--twnet-flow"], "twnet only")]:
        p = slfm("motion", "--method", "flow", *bad, tmp_path / "v.tif", "-o", tmp_path / "x.tif", check=False)
        assert p.returncode == 2 and what in p.stderr, p.stderr
    p = slfm("motion", "--method", "tw", "--flow-window", "31", tmp_path / "v.tif", "-o", tmp_path / "x.tif",
             check=False)
    assert p.returncode == 2 and "--flow-" in p.stderr, p.stderr
    for bad, what in [(["--flow-window", "14"], "window 14"), (["--flow-gate", "0"], "gate 0"),
                      (["--flow-lambda", "-1"], "lambda -1"), (["--flow-iterations", "101"], "101 iterations")]:
        p = slfm("motion", "--method", "flow", *bad, tmp_path / "v.tif", "-o", tmp_path / "x.tif", check=False)
        assert p.returncode == 1 and what in p.stderr, p.stderr
    assert not (tmp_path / "x.tif").exists()


def test_twnet_flow(tmp_path):
    """--twnet-flow: the network reads the flow-compensated view S, and its r fuses S with the X_t, TW(r) with S
    in place of X1."""
    m = random_model(tmp_path, 5, 0.5)
    views = moving_views(2, 24, 27, seed=9, drift=0.4)
    tifffile.imwrite(tmp_path / "v.tif", views, photometric="minisblack")
    slfm("motion", "--model", tmp_path / "m.safetensors", "--twnet-flow", tmp_path / "v.tif", "-o", tmp_path / "o.tif",
         "--r-map", tmp_path / "r.tif")
    got, r_got = tifffile.imread(tmp_path / "o.tif"), tifffile.imread(tmp_path / "r.tif")
    for k in range(2):
        x = tt.shift_cubic(torch.from_numpy(views[k]))
        s, vy, _ = tt.flow_compensation(views[k], x.numpy())
        assert np.abs(vy).max() > 0.1  # S is not the raw view
        _, r = reference_twnet(m, s.astype(np.float32))
        _, r_raw = reference_twnet(m, views[k])
        np.testing.assert_allclose(r_got[k], r, rtol=1e-4, atol=1e-5)
        assert np.abs(r_got[k] - r_raw).max() > 1e-3  # the raw view's r would differ
        ref = tt.tw_fuse(torch.from_numpy(s.astype(np.float32)), x, torch.from_numpy(r_got[k])).numpy()
        np.testing.assert_allclose(got[k], ref, rtol=1e-4, atol=2e-2)
    motion = json.loads(tifffile.TiffFile(tmp_path / "o.tif").pages[0].description)["motion"]
    assert motion["method"] == "twnet" and motion["flow"]["window"] == 61 and not motion["compensated"]


def test_adaptive_errors(tmp_path):
    views = moving_views(1, 8, 8, seed=3)
    tifffile.imwrite(tmp_path / "v.tif", views, photometric="minisblack")
    out = tmp_path / "c.tif"
    p = slfm("motion", "--method", "adaptive", "--r", "0.3", tmp_path / "v.tif", "-o", out, check=False)
    assert p.returncode == 2 and "per pixel" in p.stderr
    p = slfm("motion", "--method", "tw", "--adaptive-window", "15", tmp_path / "v.tif", "-o", out, check=False)
    assert p.returncode == 2 and "--adaptive-window" in p.stderr
    p = slfm("motion", "--method", "adaptive", "--adaptive-window", "14", tmp_path / "v.tif", "-o", out, check=False)
    assert p.returncode == 1 and "window 14" in p.stderr
    p = slfm("motion", "--method", "adaptive", "--adaptive-kappa", "-1", tmp_path / "v.tif", "-o", out, check=False)
    assert p.returncode == 1 and "kappa -1" in p.stderr
    assert not out.exists()
    # The default window (91) is wider than a 24x24 view allows: the corrector narrows it to the widest that
    # fits (2 * 24 - 3 = 45) rather than refuse the view.
    slfm("motion", "--method", "adaptive", tmp_path / "v.tif", "-o", out, "--r-map", tmp_path / "r.tif")
    x = tt.shift_cubic(torch.from_numpy(views[0]))
    assert_r_close(tifffile.imread(tmp_path / "r.tif"), tt.adaptive_r(x.numpy(), 45), 1)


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


def train_twice_and_resume(tmp_path, data_seed, options):
    """Two moving views as DATA; 4 steps in one run (a) and 2 + 2 with --resume (b). Returns the data directory,
    a's arrays and metadata, and b's arrays."""
    data = tmp_path / "data"
    data.mkdir()
    for i in range(2):
        tifffile.imwrite(data / f"lf{i}.tif", moving_views(1, 24, 24, seed=data_seed + i)[0])
    common = [*options, data]
    slfm("train-twnet", "--steps", "4", *common, "-o", tmp_path / "a.safetensors")
    slfm("train-twnet", "--steps", "2", *common, "-o", tmp_path / "b.safetensors")
    slfm("train-twnet", "--steps", "4", "--resume", tmp_path / "b.safetensors.ckpt", data, "-o",
         tmp_path / "b.safetensors")
    a, meta = tt.st_load(tmp_path / "a.safetensors")
    b, _ = tt.st_load(tmp_path / "b.safetensors")
    return data, a, meta, b


def test_train_twnet_and_resume(tmp_path):
    data, a, meta, b = train_twice_and_resume(tmp_path, 10, ["--crop", "16", "--batch", "2", "--seed", "3",
                                                             "--checkpoint-every", "2"])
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


def test_train_twnet_adaptive_target(tmp_path):
    """--target adaptive: the configuration (window, kappa, smoothing) travels in the checkpoint and the
    model's metadata, a resumed run reproduces the uninterrupted one bit for bit, the target option cannot
    change on resume, and a window that does not fit the crop is refused naming it."""
    plain = ["--crop", "16", "--batch", "2", "--seed", "4", "--checkpoint-every", "2"]
    data, a, meta, b = train_twice_and_resume(tmp_path, 20, plain + ["--target", "adaptive", "--adaptive-window", "31",
                                                                     "--adaptive-kappa", "3"])
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    cfg = json.loads(meta["training_config"])
    assert cfg["target"] == "adaptive" and cfg["adaptive_window"] == 31 and cfg["adaptive_kappa"] == 3
    assert cfg["adaptive_smooth"] == 1
    # The outlier-rule run differs: the target reached the loss.
    slfm("train-twnet", "--steps", "4", *plain, data, "-o", tmp_path / "o.safetensors")
    o, _ = tt.st_load(tmp_path / "o.safetensors")
    assert any(not np.array_equal(a[k], o[k]) for k in a)
    p = slfm("train-twnet", "--resume", tmp_path / "b.safetensors.ckpt", "--target", "outliers", data, "-o",
             tmp_path / "c.safetensors", check=False)
    assert p.returncode == 2 and "--resume" in p.stderr
    p = slfm("train-twnet", "--steps", "1", "--crop", "16", "--target", "adaptive", "--adaptive-window", "95", data,
             "-o", tmp_path / "d.safetensors", check=False)
    assert p.returncode == 1 and "window 95" in p.stderr and "48x48" in p.stderr


def test_twnet_compensated_model(tmp_path):
    """--adaptive-compensate: the model records its compensation ("motion_compensation" metadata); resume
    is exact; `slfm motion --method twnet` then fuses X1 - c (c from the numpy lattice estimator,
    recon/motion_compensated.h, with the model's window and kappa) with the network's r, and says so in the
    output's metadata."""
    plain = ["--crop", "16", "--batch", "2", "--seed", "4", "--checkpoint-every", "2", "--target", "adaptive",
             "--adaptive-kappa", "5"]
    data, a, meta, b = train_twice_and_resume(tmp_path, 30, plain + ["--adaptive-compensate", "--adaptive-blur-weight",
                                                                     "2"])
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert json.loads(meta["motion_compensation"]) == {"window": 91, "kappa": 5}
    cfg = json.loads(meta["training_config"])
    assert cfg["adaptive_compensate"] is True and cfg["adaptive_blur_weight"] == 2
    p = slfm("train-twnet", "--resume", tmp_path / "b.safetensors.ckpt", "--adaptive-blur-weight", "1", data, "-o",
             tmp_path / "c.safetensors", check=False)
    assert p.returncode == 2 and "--resume" in p.stderr
    views = moving_views(2, 24, 27, seed=8, drift=0.2)
    tifffile.imwrite(tmp_path / "v.tif", views, photometric="minisblack")
    slfm("motion", "--model", tmp_path / "a.safetensors", tmp_path / "v.tif", "-o", tmp_path / "o.tif", "--r-map",
         tmp_path / "r.tif")
    got, r_got = tifffile.imread(tmp_path / "o.tif"), tifffile.imread(tmp_path / "r.tif")
    for k in range(2):
        v = torch.from_numpy(views[k])
        x = tt.shift_cubic(v)
        c_ref = tt.lattice_compensation(x.numpy(), 91, 5.0)
        ref = tt.tw_fuse(v - torch.from_numpy(c_ref.astype(np.float32)), x, torch.from_numpy(r_got[k])).numpy()
        np.testing.assert_allclose(got[k], ref, rtol=1e-4, atol=1e-2)
        assert np.abs(c_ref).max() > 1  # the compensation is not vacuous on these views
        # ... and it is not the full-resolution estimator's (which the training target uses) by accident
        _, c_full = tt.adaptive_r(x.numpy(), 91, 5.0, compensate=True)
        assert np.abs(c_full - c_ref).max() > 1e-2 * np.abs(c_ref).max()
    assert json.loads(tifffile.TiffFile(tmp_path / "o.tif").pages[0].description)["motion"]["compensated"]
    # A model trained without it has no entry and is used as before: TW(r) of the raw view.
    slfm("train-twnet", "--steps", "1", *plain, data, "-o", tmp_path / "u.safetensors")
    assert "motion_compensation" not in tt.st_load(tmp_path / "u.safetensors")[1]
    slfm("motion", "--model", tmp_path / "u.safetensors", tmp_path / "v.tif", "-o", tmp_path / "u.tif", "--r-map",
         tmp_path / "ur.tif")
    u, ur = tifffile.imread(tmp_path / "u.tif"), tifffile.imread(tmp_path / "ur.tif")
    v = torch.from_numpy(views[0])
    ref = tt.tw_fuse(v, tt.shift_cubic(v), torch.from_numpy(ur[0])).numpy()
    np.testing.assert_allclose(u[0], ref, rtol=1e-4, atol=1e-2)
    assert not json.loads(tifffile.TiffFile(tmp_path / "u.tif").pages[0].description)["motion"]["compensated"]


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
