"""The published SeReNet network written independently in PyTorch (the reference the C network is
checked against), plus helpers shared by the SeReNet tests."""
import os
import struct
import subprocess

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

OUT = [64, 32, 32, 16, 16, 8, 8, 4, 1]


class UpHW(nn.Module):
    def forward(self, x):
        return F.interpolate(x, scale_factor=(1, 2, 2), mode="trilinear", align_corners=False)


class SeReNet(nn.Module):
    def __init__(self, nviews, slope=0.1):
        super().__init__()
        layers, cin = [], nviews
        for i, cout in enumerate(OUT):
            layers += [nn.Conv3d(cin, cout, 3, 1, 1, bias=True), nn.LeakyReLU(slope)]
            if i in (3, 5):
                layers.append(UpHW())
            cin = cout
        self.fusion = nn.Sequential(*layers)

    def stages(self, inp, out_hw):
        """Every stage's output: [input, conv1..conv9 (activated), up1, up2, output] like slfm's hook."""
        convs, ups = [], []
        x = inp
        for m in self.fusion:
            x = m(x)
            if isinstance(m, nn.LeakyReLU):
                convs.append(x)
            elif isinstance(m, UpHW):
                ups.append(x)
        out = F.interpolate(x[:, 0], size=out_hw, mode="bilinear", align_corners=False)
        return [inp] + convs + ups + [out]


def decompose(views, shift):
    """grid_sample depth decomposition: views [V,H,W], shift [V,D,2] (dy, dx) in pixels -> [V,D,H,W].
    The grid holds pixel centres in normalised coordinates moved by 2*shift/size."""
    V, H, W = views.shape
    D = shift.shape[1]
    ys = (2 * torch.arange(H, dtype=torch.float32) + 1) / H - 1
    xs = (2 * torch.arange(W, dtype=torch.float32) + 1) / W - 1
    gy = ys[None, None, :, None] + shift[:, :, 0, None, None] * 2 / H
    gx = xs[None, None, None, :] + shift[:, :, 1, None, None] * 2 / W
    gy, gx = torch.broadcast_tensors(gy, gx)
    grid = torch.stack([gx, gy], dim=-1).reshape(V * D, H, W, 2)
    inp = views[:, None].expand(V, D, H, W).reshape(V * D, 1, H, W)
    return F.grid_sample(inp, grid, mode="bilinear", padding_mode="zeros", align_corners=False).reshape(V, D, H, W)


def out_size(n, nnum=13, scan=3):
    return round(n * nnum / scan)


def extend_shifts(shift, margin):
    """slfm's depth margin (recon/serenet.h): the [V, D, 2] table extended by margin planes beyond each end,
    each end's shift plus the mean step over that end's last min(D - 1, 4) steps per plane."""
    D = shift.shape[1]
    k = min(D - 1, 4)
    lo = (shift[:, k] - shift[:, 0]) / k if k else torch.zeros_like(shift[:, 0])
    hi = (shift[:, D - 1] - shift[:, D - 1 - k]) / k if k else torch.zeros_like(shift[:, 0])
    steps = torch.arange(1, margin + 1, dtype=shift.dtype)[None, :, None]
    before = shift[:, :1] - steps.flip(1) * lo[:, None]
    after = shift[:, -1:] + steps * hi[:, None]
    return torch.cat([before, shift, after], dim=1)


def reconstruct(net, views, shift, nnum=13, scan=3, margin=0):
    """The reference pipeline: subtract the 1 % quantile, decompose, network, resize, clamp at 0, x100; with a
    depth margin, over the extended table and cropped back to its depths."""
    D = shift.shape[1]
    if margin:
        shift = extend_shifts(shift, margin)
    v = views - torch.quantile(views, 0.01)
    inp = decompose(v, shift)[None]
    H, W = views.shape[1:]
    out = net.stages(inp, (out_size(H, nnum, scan), out_size(W, nnum, scan)))[-1][0]
    return (torch.clamp(out, min=0) * 100)[margin:margin + D]


def save_checkpoint(net, path, wrapped):
    sd = net.state_dict()
    torch.save({"model": {"name": "serenet", "sd": sd}} if wrapped else sd, path)


def convert(pth, out, trained="no"):
    root = os.environ["SLFM_SOURCE_ROOT"]
    subprocess.run(["/usr/bin/python3", os.path.join(root, "tools", "convert_checkpoint.py"), pth, out,
                    "--trained", trained], check=True, capture_output=True)


def random_model_file(directory, seed, views=49):
    """A SeReNet with PyTorch's initialisation (seeded), converted to an untrained slfm model file in directory;
    returns its path (the torch checkpoint is directory/ck.pth)."""
    torch.manual_seed(seed)
    net = SeReNet(views).eval()
    pth = os.path.join(str(directory), "ck.pth")
    save_checkpoint(net, pth, True)
    out = os.path.join(str(directory), "random.safetensors")
    convert(pth, out, "no")
    return out


def rel_max_err(got, ref):
    got, ref = np.asarray(got, np.float64), np.asarray(ref, np.float64)
    scale = np.abs(ref).max()
    return np.abs(got - ref).max() / (scale if scale > 0 else 1.0)


def write_f32(path, a):
    np.ascontiguousarray(a, dtype="<f4").tofile(path)


def read_f32(path, shape):
    return np.fromfile(path, dtype="<f4").reshape(shape)
