"""F-SeReNet (recon/fserenet.h) against the same network written independently in PyTorch 1.13
(float64): SeReNet's first six layers (frozen), the padded 3D U-Net head (max-pools, trilinear x2 in all
dimensions, skip concatenations), the crop and the final resize. The C forward output and the head's
parameter gradient of <out, G> (G random) to 1e-4 / 1e-3 of their largest values, on sizes whose depth,
height and width need padding to multiples of 4 and on sizes that need none."""
import os
import subprocess
import tempfile

import numpy as np
import pytest
import torch
import torch.nn as nn
import torch.nn.functional as F

import serenet_torch_ref as ref

TOOL = os.environ.get("SLFM_TEST_FSERENET_TOOL")


class AxialHead(nn.Module):
    """The U-Net of recon/fserenet.h; parameter order = slfm's flat buffer (axial.0 ... axial.5)."""

    def __init__(self, slope=0.1):
        super().__init__()
        self.axial = nn.ModuleList([nn.Conv3d(ci, co, 3, 1, 1) for ci, co in
                                    [(8, 8), (8, 16), (16, 16), (32, 8), (16, 8), (8, 1)]])
        self.slope = slope

    def forward(self, x, out_hw):
        act = lambda t: F.leaky_relu(t, self.slope)
        up = lambda t: F.interpolate(t, scale_factor=2, mode="trilinear", align_corners=False)
        D, H, W = x.shape[2:]
        pad = [(-n) % 4 for n in (D, H, W)]
        x0 = F.pad(x, (0, pad[2], 0, pad[1], 0, pad[0]))
        c = self.axial
        e1 = act(c[0](x0))
        e2 = act(c[1](F.max_pool3d(e1, 2)))
        bt = act(c[2](F.max_pool3d(e2, 2)))
        d2 = act(c[3](torch.cat([up(bt), e2], dim=1)))
        d1 = act(c[4](torch.cat([up(d2), e1], dim=1)))
        f = act(c[5](d1))[:, :, :D, :H, :W]
        return F.interpolate(f[:, 0], size=out_hw, mode="bilinear", align_corners=False)[0]


def base_until_conv6(net, inp):
    x = inp
    for m in list(net.fusion)[:13]:  # conv 1-4, the x2 upsampling, conv 5-6 with their activations
        x = m(x)
    return x


@pytest.mark.parametrize("nv,nd,h,w,seed", [(5, 5, 5, 6, 1), (3, 8, 4, 4, 2), (4, 3, 3, 7, 3)])
def test_fserenet_matches_torch(nv, nd, h, w, seed):
    torch.manual_seed(seed)
    base = ref.SeReNet(nv).double()
    head = AxialHead().double()
    with torch.no_grad():
        for p in list(base.parameters()) + list(head.parameters()):
            p.mul_(2.0)  # activations of order 1 through the deep stack
    bflat = np.concatenate([p.detach().numpy().ravel() for p in base.parameters()]).astype(np.float32)
    hflat = np.concatenate([p.detach().numpy().ravel() for p in head.parameters()]).astype(np.float32)
    for net, flat in ((base, bflat), (head, hflat)):
        pos = 0
        with torch.no_grad():
            for p in net.parameters():
                p.copy_(torch.from_numpy(flat[pos:pos + p.numel()].astype(np.float64)).view_as(p))
                pos += p.numel()
    rng = np.random.default_rng(seed)
    views = rng.uniform(0, 2, (nv, h, w)).astype(np.float32)
    shift = rng.uniform(-1.5, 1.5, (nv, nd, 2)).astype(np.float32)
    oh, ow = ref.out_size(h), ref.out_size(w)
    g = rng.normal(size=(nd, oh, ow)).astype(np.float32)
    with tempfile.TemporaryDirectory() as d:
        paths = {}
        for name, a in (("base", bflat), ("head", hflat), ("views", views), ("shift", shift), ("dout", g)):
            paths[name] = os.path.join(d, name + ".f32")
            ref.write_f32(paths[name], a)
        subprocess.run([TOOL, str(nv), str(nd), str(h), str(w), paths["base"], paths["head"], paths["views"],
                        paths["shift"], paths["dout"], d], check=True)
        c_out = np.fromfile(os.path.join(d, "out.f32"), "<f4")
        c_grad = np.fromfile(os.path.join(d, "grad.f32"), "<f4")
    inp = ref.decompose(torch.from_numpy(views.astype(np.float64)), torch.from_numpy(shift.astype(np.float64)))[None]
    with torch.no_grad():
        x = base_until_conv6(base, inp)
    out = head(x, (oh, ow))
    assert out.shape == (nd, oh, ow)
    assert float(out.detach().abs().max()) > 1e-3  # not a dead network: the comparison means something
    e = ref.rel_max_err(c_out, out.detach().numpy().ravel())
    assert e < 1e-4, f"output: relative max error {e:.3g}"
    (out * torch.from_numpy(g.astype(np.float64))).sum().backward()
    pos = 0
    for name, p in head.named_parameters():
        n = p.numel()
        e = ref.rel_max_err(c_grad[pos:pos + n], p.grad.numpy().ravel())
        assert e < 1e-3, f"{name}: relative max error {e:.3g}"
        pos += n
    assert pos == c_grad.size
