"""slfm's motion correction against PyTorch 1.13: ShiftCubic against grid_sample (bicubic, reflection),
the outlier-substituted target and the time-weighted fusion, every TW-Net activation (1e-4 relative),
the self-supervised loss and every parameter gradient (1e-3 relative), and Adam against torch.optim.Adam.
The C side runs through tests/twnet_tool.c; the torch side is tests/py/twnet_torch.py."""
import os
import subprocess
import sys
import tempfile

import numpy as np
import pytest
import torch

sys.path.insert(0, os.path.dirname(__file__))
import twnet_torch as tt  # noqa: E402

TOOL = os.environ["SLFM_TEST_TWNET_TOOL"]


def run(*args):
    subprocess.run([TOOL, *map(str, args)], check=True)


def rel_err(got, ref):
    got, ref = np.asarray(got, np.float64), np.asarray(ref, np.float64)
    return float(np.max(np.abs(got - ref)) / max(np.max(np.abs(ref)), 1e-12))


def random_model(seed):
    torch.manual_seed(seed)
    m = tt.TWNet()
    with torch.no_grad():  # r well inside (0, 1) so no gradient vanishes
        m.tail.bias.fill_(0.5)
    return m


def moving_view(h, w, seed):
    """A view [3h, 3w] of blobs whose phases were exposed at different instants (a drift), plus noise."""
    rng = np.random.default_rng(seed)
    H, W = 3 * h, 3 * w
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    view = np.full((H, W), 10.0)
    centres = rng.uniform(0, 1, (12, 2)) * [H, W]
    for t, k in enumerate(tt.ORDER):
        i, j = divmod(k, 3)
        dy, dx = 0.6 * (t - 4), -0.4 * (t - 4)
        img = np.full((H, W), 10.0)
        for cy, cx in centres:
            img += 200 * np.exp(-((yy - cy - dy) ** 2 + (xx - cx - dx) ** 2) / (2 * 2.5 ** 2))
        view[i::3, j::3] = img[i::3, j::3]
    return (view + rng.normal(0, 1.0, view.shape)).astype(np.float32)


def test_param_count():
    assert tt.count_params(tt.TWNet()) == 144753


@pytest.mark.parametrize("h,w", [(7, 9), (16, 16), (20, 23)])
def test_sample_matches_torch(h, w, tmp_path):
    """x1, phases, ShiftCubic X_t (= grid_sample bicubic/reflection), target and outlier count."""
    view = moving_view(h, w, seed=h * 100 + w)
    m = random_model(0)
    tt.st_save(tmp_path / "m.st", m.state_arrays())
    tt.st_save(tmp_path / "in.st", {"view": view})
    run("loss", tmp_path / "m.st", tmp_path / "in.st", tmp_path / "out.st", 0.01)
    got, _ = tt.st_load(tmp_path / "out.st")
    ref = tt.make_sample(view)
    for k in ("x1", "phases", "x", "target"):
        assert rel_err(got[k], ref[k].numpy()) < 1e-5, k
    assert abs(int(got["loss"][3]) - ref["outliers"]) <= 1
    # The fixture moves, so some pixels are outliers, but not all.
    assert 0 < ref["outliers"] < 9 * h * w


@pytest.mark.parametrize("h,w", [(16, 16), (20, 23)])
def test_adaptive_sample_matches_torch(h, w, tmp_path):
    """The adaptive target (train-twnet --target adaptive): TW of the normalised crop with the r map of
    recon/motion_adaptive.h, against the numpy estimator and the torch fusion; no pixel is an outlier."""
    view = moving_view(h, w, seed=h * 100 + w + 7)
    m = random_model(0)
    tt.st_save(tmp_path / "m.st", m.state_arrays())
    tt.st_save(tmp_path / "in.st", {"view": view})
    run("loss", tmp_path / "m.st", tmp_path / "in.st", tmp_path / "out.st", 0.01, 15, 4, 3)
    got, _ = tt.st_load(tmp_path / "out.st")
    ref = tt.make_sample(view)
    r = tt.adaptive_r(ref["x"].numpy(), 15, 4.0, 3)
    target = tt.tw_fuse(ref["x1"], ref["x"], torch.from_numpy(r.astype(np.float32))).numpy()
    assert rel_err(got["x"], ref["x"].numpy()) < 1e-5
    assert rel_err(got["target"], target) < 1e-4
    assert int(got["loss"][3]) == 0
    # The view drifts: the estimator lowers r, so the target is not the raw view.
    assert r.mean() < 0.8 and rel_err(target, ref["x1"].numpy()) > 1e-2
    # With compensation (and a blur weight): the sample's raw term is X1 - c, in the target and in the loss.
    run("loss", tmp_path / "m.st", tmp_path / "in.st", tmp_path / "outc.st", 0.01, 15, 4, 3, 1, 2.5)
    got, _ = tt.st_load(tmp_path / "outc.st")
    r, c = tt.adaptive_r(ref["x"].numpy(), 15, 4.0, 3, compensate=True, blur_weight=2.5)
    x1c = ref["x1"] - torch.from_numpy(c.astype(np.float32))
    target = tt.tw_fuse(x1c, ref["x"], torch.from_numpy(r.astype(np.float32))).numpy()
    assert rel_err(got["x1"], x1c.numpy()) < 1e-4 and rel_err(got["target"], target) < 1e-4
    assert rel_err(x1c.numpy(), ref["x1"].numpy()) > 1e-3  # the compensation is not vacuous
    loss_ref = ((tt.tw_fuse(x1c, ref["x"], torch.from_numpy(got["r"].reshape(x1c.shape))) - torch.from_numpy(target))
                ** 2).mean()
    assert abs(float(got["loss"][1]) - float(loss_ref)) <= 1e-4 * float(loss_ref) + 1e-9


@pytest.mark.parametrize("r", [0.0, 0.3, 0.8, 1.0])
def test_global_fusion_matches_torch(r, tmp_path):
    view = moving_view(11, 13, seed=5)
    tt.st_save(tmp_path / "in.st", {"view": view})
    run("correct", tmp_path / "in.st", tmp_path / "out.st", r)
    got, _ = tt.st_load(tmp_path / "out.st")
    v = torch.from_numpy(view)
    ref = tt.tw_fuse(v, tt.shift_cubic(v), torch.tensor(r)).numpy()
    assert rel_err(got["tw"], ref) < 1e-5


@pytest.mark.parametrize("h,w", [(16, 16), (20, 23)])
def test_forward_every_layer(h, w, tmp_path):
    m = random_model(1)
    rng = np.random.default_rng(7)
    phases = rng.uniform(0, 1, (9, h, w)).astype(np.float32)
    tt.st_save(tmp_path / "m.st", m.state_arrays())
    tt.st_save(tmp_path / "in.st", {"phases": phases})
    run("forward", tmp_path / "m.st", tmp_path / "in.st", tmp_path / "out.st")
    got, _ = tt.st_load(tmp_path / "out.st")
    acts = {}
    with torch.no_grad():
        r = m(torch.from_numpy(phases)[None], acts)
    names = ["input", "head", "enc1", "pool1", "enc2", "pool2", "enc3", "pool3", "enc4", "pool4",
             "bottleneck", "up4", "dec4", "up3", "dec3", "up2", "dec2", "up1", "dec1", "expand", "shuffle", "tail"]
    for name in names:
        assert got[name].shape == tuple(acts[name].shape[1:]), name
        assert rel_err(got[name], acts[name][0].numpy()) < 1e-4, name
    assert rel_err(got["r"], r[0, 0].numpy()) < 1e-4
    assert rel_err(got["r_infer"], r[0, 0].numpy()) < 1e-4  # the fused inference path


@pytest.mark.parametrize("h,w,lam", [(16, 16, 0.01), (20, 23, 0.1)])
def test_loss_and_gradients(h, w, lam, tmp_path):
    m = random_model(2)
    view = moving_view(h, w, seed=3)
    tt.st_save(tmp_path / "m.st", m.state_arrays())
    tt.st_save(tmp_path / "in.st", {"view": view})
    run("loss", tmp_path / "m.st", tmp_path / "in.st", tmp_path / "out.st", lam)
    got, _ = tt.st_load(tmp_path / "out.st")
    sample = tt.make_sample(view)
    loss, mse, reg, r = tt.loss_fn(m, sample, lam)
    m.zero_grad()
    loss.backward()
    assert abs(got["loss"][0] - loss.item()) <= 1e-4 * abs(loss.item())
    assert abs(got["loss"][1] - mse.item()) <= 1e-4 * abs(mse.item())
    assert abs(got["loss"][2] - reg.item()) <= 1e-4 * abs(reg.item())
    assert rel_err(got["r"], r.detach().numpy()) < 1e-4
    for name, p in m.named_parameters():
        e = rel_err(got["grad." + name], p.grad.numpy())
        assert e < 1e-3, f"{name}: {e}"


def test_adam_matches_torch(tmp_path):
    rng = np.random.default_rng(11)
    n, steps = 257, 6
    p0 = rng.normal(0, 1, n).astype(np.float32)
    g = rng.normal(0, 1, (steps, n)).astype(np.float32)
    g[:, :5] = 0  # zero gradients take the eps path
    lr, b1, b2, eps = 1e-3, 0.9, 0.999, 1e-8
    tt.st_save(tmp_path / "in.st", {"p": p0, "g": g})
    run("adam", tmp_path / "in.st", tmp_path / "out.st", lr, b1, b2, eps)
    got, _ = tt.st_load(tmp_path / "out.st")
    p = torch.nn.Parameter(torch.from_numpy(p0.copy()))
    opt = torch.optim.Adam([p], lr=lr, betas=(b1, b2), eps=eps)
    for t in range(steps):
        p.grad = torch.from_numpy(g[t])
        opt.step()
    st = opt.state[p]
    np.testing.assert_allclose(got["p"], p.detach().numpy(), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(got["m"], st["exp_avg"].numpy(), rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(got["v"], st["exp_avg_sq"].numpy(), rtol=1e-6, atol=1e-10)
