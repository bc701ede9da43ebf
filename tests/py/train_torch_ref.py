"""SeReNet's self-supervised loss written independently in PyTorch (float64): depth decomposition,
network, final resize, forward projection through the angular PSFs (per-depth conv2d with the flipped
kernel, sum over depths, bilinear resize align_corners=False, as the reference writes it), NLL-MPG
(or L1 / MSE) and the non-negativity penalty. Shared by the trainer tests."""
import numpy as np
import torch
import torch.nn.functional as F

import serenet_torch_ref as ref

EPS = 1e-3  # slfm's SLFM_NLL_LAMBDA_EPS


ST_MIN = -1.0  # slfm's SLFM_NLL_STRAIGHT_THROUGH_MIN


def nll_mpg_clamped(y, lc, mu, sigma):
    """Per-pixel NLL of the mixed Poisson-Gaussian camera at lc >= 0 (recon/nll_mpg.h)."""
    r = y - mu
    if sigma == 0:
        x = torch.clamp(r, min=0)
        return lc - x * torch.log(lc + EPS) + torch.lgamma(x + 1)
    u = -3 + torch.arange(19, dtype=torch.float64) / 3
    lw = torch.log_softmax(-0.5 * u * u, dim=0)
    x = torch.clamp(r[..., None] + sigma * u, min=0)
    a = lw + x * torch.log(lc[..., None] + EPS) - lc[..., None] - torch.lgamma(x + 1)
    return -torch.logsumexp(a, dim=-1)


class _NllStraightThrough(torch.autograd.Function):
    """The value at max(lambda, 0); the gradient: exact for lambda > 0, below that the derivative at 0+
    bounded below by ST_MIN (a straight-through gradient of at most unit push)."""

    @staticmethod
    def forward(ctx, lam, y, mu, sigma):
        with torch.enable_grad():
            lc = torch.clamp(lam.detach(), min=0).requires_grad_()
            loss = nll_mpg_clamped(y, lc, mu, sigma)
            (g,) = torch.autograd.grad(loss.sum(), lc)
        g = torch.where(lam > 0, g, torch.clamp(g, min=ST_MIN))
        ctx.save_for_backward(g)
        return loss.detach()

    @staticmethod
    def backward(ctx, go):
        (g,) = ctx.saved_tensors
        return go * g, None, None, None


def nll_mpg(y, lam, mu, sigma):
    return _NllStraightThrough.apply(lam, y, mu, sigma)


def pixel_loss(kind, y, lam, mu, sigma):
    if kind == "nll-mpg":
        return nll_mpg(y, lam, mu, sigma)
    if kind == "l1":
        return torch.abs(lam - (y - mu))
    return (lam - (y - mu)) ** 2


def project(vol, kernels, radius, views, mh, mw):
    """vol [D,H,W] -> [len(views), mh, mw]; kernels[a][d] are (2r+1)^2 tensors."""
    out = []
    for a in views:
        acc = 0
        for d, r in enumerate(radius):
            k = torch.flip(kernels[a][d], dims=(0, 1))[None, None]
            acc = acc + F.conv2d(vol[d][None, None], k, padding=r)[0, 0]
        out.append(acc)
    return F.interpolate(torch.stack(out)[None], size=(mh, mw), mode="bilinear", align_corners=False)[0]


def read_kernels(path, nviews, radius):
    flat = np.fromfile(path, dtype="<f4").astype(np.float64)
    kernels, pos = [], 0
    for _ in range(nviews):
        row = []
        for r in radius:
            n = (2 * r + 1) ** 2
            row.append(torch.from_numpy(flat[pos:pos + n].reshape(2 * r + 1, 2 * r + 1).copy()))
            pos += n
        kernels.append(row)
    assert pos == flat.size
    return kernels


def set_params(net, flat):
    """Loads slfm's flat parameter buffer (state-dict order) into the network."""
    pos = 0
    with torch.no_grad():
        for _, p in net.named_parameters():
            n = p.numel()
            p.copy_(torch.from_numpy(np.asarray(flat[pos:pos + n], np.float64)).view_as(p))
            pos += n
    assert pos == len(flat)


def flat_grad(net):
    return np.concatenate([p.grad.detach().numpy().ravel() for _, p in net.named_parameters()])


def serenet_loss(net, inp_views, meas, shift, kernels, radius, views, loss, mu, sigma, nonneg, gain=100.0, nnum=13,
                 scan=3):
    """The trainer's step-4 loss for one patch (volume = gain * network output); float64 tensors."""
    V, P, _ = inp_views.shape
    oh = ref.out_size(P, nnum, scan)
    stages = net.stages(ref.decompose(inp_views, shift)[None], (oh, oh))
    b, vol = stages[9], stages[-1][0]
    lam = project(gain * vol, kernels, radius, views, P, P)
    data = pixel_loss(loss, meas[views], lam, mu, sigma).mean()
    pen = nonneg * (torch.abs(b) - b).mean()
    return data + pen, vol, lam
