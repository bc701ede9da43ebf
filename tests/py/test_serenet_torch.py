"""slfm's SeReNet against the same network in PyTorch 1.13 (random weights): every stage and the end
result to 1e-4 relative max error, for odd sizes and depths 5-21; the depth decomposition against
grid_sample with random sub-pixel shifts, some beyond the border; extreme inputs; patches."""
import os
import subprocess
import tempfile

import numpy as np
import pytest
import torch

import serenet_torch_ref as ref

TOOL = os.environ.get("SLFM_TEST_SERENET_TOOL")
V = 49


def run_tool(*args, check=True):
    return subprocess.run([TOOL] + [str(a) for a in args], check=check, capture_output=True, text=True)


_models = {}


def model_for(wrapped):
    """One random network per checkpoint form, converted once per session (conversion imports torch)."""
    if wrapped not in _models:
        torch.manual_seed(1234 + wrapped)
        net = ref.SeReNet(V).eval()
        d = tempfile.mkdtemp(prefix="slfm-serenet-")
        pth, model = os.path.join(d, "ck.pth"), os.path.join(d, "model.safetensors")
        ref.save_checkpoint(net, pth, wrapped)
        ref.convert(pth, model)
        _models[wrapped] = (net, model)
    return _models[wrapped]


def make_case(d, seed, D, H, W, wrapped, shift_range=2.5):
    net, model = model_for(wrapped)
    rng = np.random.default_rng(seed)
    views = rng.uniform(0, 1000, (V, H, W)).astype(np.float32)
    shift = rng.uniform(-shift_range, shift_range, (V, D, 2)).astype(np.float32)
    return net, model, views, shift


@pytest.mark.parametrize("D,H,W,wrapped", [(5, 7, 9, False), (13, 11, 16, True), (21, 15, 13, False),
                                            (1, 1, 2, False), (2, 3, 1, True)])
def test_every_stage_matches_torch(D, H, W, wrapped):
    with tempfile.TemporaryDirectory() as d:
        net, model, views, shift = make_case(d, D * 100 + H, D, H, W, wrapped)
        ref.write_f32(os.path.join(d, "v.f32"), views)
        ref.write_f32(os.path.join(d, "s.f32"), shift)
        run_tool("layers", model, os.path.join(d, "v.f32"), os.path.join(d, "s.f32"), V, D, H, W, d)
        with torch.no_grad():
            inp = ref.decompose(torch.from_numpy(views), torch.from_numpy(shift))[None]
            OH, OW = ref.out_size(H), ref.out_size(W)
            stages = ref.stages_list = net.stages(inp, (OH, OW))
            recon = ref.reconstruct(net, torch.from_numpy(views), torch.from_numpy(shift)).numpy()
        for s, t in enumerate(stages):
            t = t.numpy()[0]
            got = ref.read_f32(os.path.join(d, f"stage_{s:02d}.f32"), t.shape)
            e = ref.rel_max_err(got, t)
            assert e < 1e-4, f"stage {s} {t.shape}: relative max error {e:.3g}"
        got = ref.read_f32(os.path.join(d, "recon.f32"), recon.shape)
        e = ref.rel_max_err(got, recon)
        assert e < 1e-4, f"reconstruction: relative max error {e:.3g}"
        assert recon.shape == (D, OH, OW)


def test_decomposition_matches_grid_sample_beyond_the_border():
    rng = np.random.default_rng(7)
    Vd, D, H, W = 6, 9, 13, 10
    views = rng.standard_normal((Vd, H, W)).astype(np.float32)
    # Sub-pixel shifts, a few whole images beyond the border, and exact integers.
    shift = rng.uniform(-3, 3, (Vd, D, 2)).astype(np.float32)
    shift[0, :3] = [[H + 0.5, 0.25], [-H - 2.75, 1.5], [0.3, W + 0.1]]
    shift[1, :2] = [[-0.999, -W + 0.5], [2.0, -1.0]]
    with tempfile.TemporaryDirectory() as d:
        ref.write_f32(os.path.join(d, "v.f32"), views)
        ref.write_f32(os.path.join(d, "s.f32"), shift)
        run_tool("decompose", os.path.join(d, "v.f32"), os.path.join(d, "s.f32"), Vd, D, H, W, os.path.join(d, "o.f32"))
        got = ref.read_f32(os.path.join(d, "o.f32"), (Vd, D, H, W))
    want = ref.decompose(torch.from_numpy(views), torch.from_numpy(shift)).numpy()
    assert ref.rel_max_err(got, want) < 1e-4
    assert np.all(got[0, 0] == 0) and np.all(got[0, 1] == 0)  # moved fully off the image


@pytest.mark.parametrize("kind", ["zeros", "hot", "saturated"])
def test_extreme_inputs_match_torch(kind):
    D, H, W = 5, 9, 8
    with tempfile.TemporaryDirectory() as d:
        net, model, views, shift = make_case(d, 11, D, H, W, False)
        if kind == "zeros":
            views[:] = 0
        elif kind == "hot":
            views[:] = 0
            views[3, 4, 5] = 65535
        else:
            views[:] = 65535
        ref.write_f32(os.path.join(d, "v.f32"), views)
        ref.write_f32(os.path.join(d, "s.f32"), shift)
        run_tool("layers", model, os.path.join(d, "v.f32"), os.path.join(d, "s.f32"), V, D, H, W, d)
        with torch.no_grad():
            want = ref.reconstruct(net, torch.from_numpy(views), torch.from_numpy(shift)).numpy()
        got = ref.read_f32(os.path.join(d, "recon.f32"), want.shape)
        assert np.all(np.isfinite(got)) and got.min() >= 0
        assert ref.rel_max_err(got, want) < 1e-4


def test_nan_input_is_a_clear_error():
    D, H, W = 5, 7, 7
    with tempfile.TemporaryDirectory() as d:
        net, model, views, shift = make_case(d, 12, D, H, W, False)
        views[17, 2, 3] = np.nan
        ref.write_f32(os.path.join(d, "v.f32"), views)
        ref.write_f32(os.path.join(d, "s.f32"), shift)
        r = run_tool("layers", model, os.path.join(d, "v.f32"), os.path.join(d, "s.f32"), V, D, H, W, d, check=False)
        assert r.returncode != 0
        assert "input view 17 has a non-finite value" in r.stderr and "(2, 3)" in r.stderr


@pytest.mark.parametrize("H,W,patch,overlap", [(31, 23, 13, 4), (22, 35, 17, 6)])
def test_patched_equals_unpatched(H, W, patch, overlap):
    D = 3
    with tempfile.TemporaryDirectory() as d:
        net, model, views, shift = make_case(d, 13, D, H, W, False)
        ref.write_f32(os.path.join(d, "v.f32"), views)
        ref.write_f32(os.path.join(d, "s.f32"), shift)
        args = [model, os.path.join(d, "v.f32"), os.path.join(d, "s.f32"), V, D, H, W]
        run_tool("patch", *args, 0, 0, -1, os.path.join(d, "whole.f32"))
        run_tool("patch", *args, patch, overlap, -1, os.path.join(d, "patched.f32"))
        run_tool("patch", *args, patch, overlap, 0, os.path.join(d, "nohalo.f32"))
        shape = (D, ref.out_size(H), ref.out_size(W))
        whole = ref.read_f32(os.path.join(d, "whole.f32"), shape)
        patched = ref.read_f32(os.path.join(d, "patched.f32"), shape)
        nohalo = ref.read_f32(os.path.join(d, "nohalo.f32"), shape)
        # Patches with the receptive-field halo reproduce the unpatched network (here even at the border).
        assert ref.rel_max_err(patched, whole) < 1e-4
        # Without a halo (the reference's scheme) every pixel of an overlap narrower than the receptive
        # field sees some patch's zero padding, so the result differs: the halo is what makes it exact.
        assert np.all(np.isfinite(nohalo))
        assert ref.rel_max_err(nohalo, whole) > 1e-3
        # With the unpatched whole run as the reference: the reference network computed in torch.
        with torch.no_grad():
            inp = ref.decompose(torch.from_numpy(views - np.quantile(views, 0.01).astype(np.float32)),
                                torch.from_numpy(shift))[None]
            want = net.stages(inp, shape[1:])[-1][0].numpy()
        assert ref.rel_max_err(whole, want) < 1e-4
