"""The projector against PyTorch 1.13 (CPU, float64): the forward model written as SeReNet's reference
writes it (per-depth 2D convolution with the angular PSF, sum over depths, bilinear resize with
align_corners=False), and the back projection against torch autograd of that forward model."""
import os
import subprocess
import tempfile

import numpy as np
import tifffile
import torch
import torch.nn.functional as F


def forward_torch(vol, kernels, radius, views, mh, mw):
    """vol [D,H,W], kernels[a][d] (2r+1)^2 arrays -> [len(views), mh, mw]."""
    out = []
    for a in views:
        acc = 0
        for d, r in enumerate(radius):
            k = torch.as_tensor(kernels[a][d], dtype=torch.float64)
            # conv2d is a correlation: flip the kernel to convolve.
            k = torch.flip(k, dims=(0, 1))[None, None]
            acc = acc + F.conv2d(vol[d][None, None], k, padding=r)[0, 0]
        out.append(acc)
    full = torch.stack(out)[None]
    return F.interpolate(full, size=(mh, mw), mode="bilinear", align_corners=False)[0]


def run_case(tmp, h, w, mh, mw, radius, nviews, views, seed):
    rng = np.random.default_rng(seed)
    rmax = max(radius)
    side = 2 * rmax + 1
    kernels = [[rng.random((2 * r + 1, 2 * r + 1)).astype(np.float32) for r in radius] for _ in range(nviews)]
    pages = np.zeros((nviews * len(radius), side, side), np.float32)
    for a in range(nviews):
        for d, r in enumerate(radius):
            pages[a * len(radius) + d, rmax - r:rmax + r + 1, rmax - r:rmax + r + 1] = kernels[a][d]
    vol = rng.random((len(radius), h, w)).astype(np.float32)
    meas = rng.standard_normal((len(views), mh, mw)).astype(np.float32)
    paths = {n: os.path.join(tmp, n + ".tif") for n in ("k", "v", "m", "f", "b")}
    tifffile.imwrite(paths["k"], pages, photometric="minisblack")
    tifffile.imwrite(paths["v"], vol, photometric="minisblack")
    tifffile.imwrite(paths["m"], meas, photometric="minisblack")
    subprocess.run([os.environ["SLFM_TEST_PROJECTOR_TOOL"], paths["k"], str(nviews),
                    ",".join(map(str, radius)), paths["v"], paths["m"], str(mh), str(mw),
                    ",".join(map(str, views)), paths["f"], paths["b"]], check=True)
    fwd = tifffile.imread(paths["f"]).reshape(len(views), mh, mw)
    bwd = tifffile.imread(paths["b"]).reshape(len(radius), h, w)

    x = torch.tensor(vol, dtype=torch.float64, requires_grad=True)
    ref = forward_torch(x, kernels, radius, views, mh, mw)
    np.testing.assert_allclose(fwd, ref.detach().numpy(), rtol=0, atol=2e-6 * float(ref.abs().max()))
    (grad,) = torch.autograd.grad(ref, x, grad_outputs=torch.tensor(meas, dtype=torch.float64))
    np.testing.assert_allclose(bwd, grad.numpy(), rtol=0, atol=2e-6 * float(grad.abs().max()))


def test_projector_matches_torch_forward_and_autograd():
    with tempfile.TemporaryDirectory() as tmp:
        # 63x-1.4-like ratio 3/13 (43 -> 10), odd sizes, radii from 0 to beyond the volume's half size.
        run_case(tmp, 43, 39, 10, 9, [0, 4, 11, 25], 5, [2, 0, 4, 2], seed=1)
        # Even sizes, upsampling in one axis.
        run_case(tmp, 20, 32, 26, 8, [3, 1], 3, [1], seed=2)
