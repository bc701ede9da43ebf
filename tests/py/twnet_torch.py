"""The PyTorch reference of slfm's motion correction: TW-Net (recon/twnet.h), ShiftCubic and the
time-weighted fusion (recon/motion_tw.h), the self-supervised loss (recon/twnet_train.h), and a minimal
safetensors reader/writer (Debian's torch has none). Used by the golden tests and the benchmark; run it
with Debian's /usr/bin/python3."""
import json
import struct

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

ORDER = [6, 7, 8, 5, 2, 1, 0, 3, 4]
CENTRE_TIME = 4
LAYERS = [("head", 9, 16, 3), ("enc1", 16, 16, 3), ("enc2", 16, 32, 3), ("enc3", 32, 32, 3),
          ("enc4", 32, 64, 3), ("bottleneck", 64, 64, 3), ("dec4", 128, 32, 3), ("dec3", 64, 32, 3),
          ("dec2", 64, 16, 3), ("dec1", 32, 16, 3), ("expand", 16, 144, 1), ("tail", 16, 1, 3)]


# ---- safetensors ----
def st_save(path, tensors, metadata=None):
    header, blobs, offset = {}, [], 0
    if metadata:
        header["__metadata__"] = {str(k): str(v) for k, v in metadata.items()}
    for name, arr in tensors.items():
        a = np.ascontiguousarray(np.asarray(arr, dtype=np.float32))
        b = a.astype("<f4").tobytes()
        header[name] = {"dtype": "F32", "shape": list(a.shape), "data_offsets": [offset, offset + len(b)]}
        blobs.append(b)
        offset += len(b)
    h = json.dumps(header).encode()
    h += b" " * ((8 - len(h) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(h)))
        f.write(h)
        for b in blobs:
            f.write(b)


def st_load(path):
    with open(path, "rb") as f:
        data = f.read()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8:8 + n])
    meta = header.pop("__metadata__", {})
    out = {}
    for name, e in header.items():
        assert e["dtype"] == "F32", e
        b0, b1 = e["data_offsets"]
        out[name] = np.frombuffer(data[8 + n + b0:8 + n + b1], dtype="<f4").reshape(e["shape"]).copy()
    return out, meta


# ---- the network ----
class TWNet(nn.Module):
    def __init__(self):
        super().__init__()
        for name, cin, cout, k in LAYERS:
            setattr(self, name, nn.Conv2d(cin, cout, k, padding=k // 2))

    def forward(self, x, acts=None):
        """x: [B, 9, h, w] normalised phase sub-images (phase order). Returns r [B, 1, 3h, 3w]."""
        h, w = x.shape[-2:]
        hp, wp = -(-h // 16) * 16, -(-w // 16) * 16
        keep = (lambda k, v: acts.__setitem__(k, v)) if acts is not None else (lambda k, v: None)
        x = F.pad(x, (0, wp - w, 0, hp - h), mode="replicate")
        keep("input", x)
        x = self.head(x)
        keep("head", x)
        skips = []
        for i, conv in enumerate([self.enc1, self.enc2, self.enc3, self.enc4], start=1):
            s = F.relu(conv(x))
            keep(f"enc{i}", s)
            skips.append(s)
            x = F.max_pool2d(s, 2)
            keep(f"pool{i}", x)
        x = F.relu(self.bottleneck(x))
        keep("bottleneck", x)
        for i, conv in zip([4, 3, 2, 1], [self.dec4, self.dec3, self.dec2, self.dec1]):
            u = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)
            keep(f"up{i}", u)
            x = F.relu(conv(torch.cat([u, skips[i - 1]], dim=1)))
            keep(f"dec{i}", x)
        e = self.expand(x)
        keep("expand", e)
        p = F.relu(F.pixel_shuffle(e, 3))
        keep("shuffle", p)
        z = self.tail(p)
        keep("tail", z)
        return torch.sigmoid(z)[..., :3 * h, :3 * w]

    def state_arrays(self):
        return {k: v.detach().numpy() for k, v in self.state_dict().items()}

    def load_arrays(self, arrays):
        self.load_state_dict({k: torch.from_numpy(np.asarray(arrays[k])) for k in self.state_dict()})


def count_params(model):
    return sum(p.numel() for p in model.parameters())


# ---- motion correction ----
def split_phases(view):
    """[..., 3h, 3w] -> [..., 9, h, w], phase k = 3i + j holds view[3p + i, 3q + j]."""
    *lead, H, W = view.shape
    h, w = H // 3, W // 3
    v = view.reshape(*lead, h, 3, w, 3)
    v = v.permute(*range(len(lead)), len(lead) + 1, len(lead) + 3, len(lead), len(lead) + 2)
    return v.reshape(*lead, 9, h, w)


def make_coord(h, w):
    """Pixel-centre coordinates in [-1, 1], [h, w, 2] as (x, y) (the reference's make_coord().flip(-1))."""
    ys = -1 + (2 * torch.arange(h).float() + 1) / h
    xs = -1 + (2 * torch.arange(w).float() + 1) / w
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx, gy], dim=-1)


def shift_cubic(view, order=ORDER):
    """view [3h, 3w] -> X [9, 3h, 3w]: the phase sub-image of time t resampled onto the full grid with
    grid_sample (bicubic, reflection, align_corners=False) on the reference's scan-position grid."""
    H, W = view.shape
    x0 = split_phases(view)[order]                       # [9, h, w] in time order
    pos = torch.tensor([[k % 3, k // 3] for k in order], dtype=torch.float32) - 1.0   # (x, y)
    flow = pos - pos[8:9]
    grid = make_coord(H, W)[None].repeat(9, 1, 1, 1) - 2 * flow.reshape(9, 1, 1, 2) / torch.tensor([W, H]).float()
    out = F.grid_sample(x0[:, None], grid, mode="bicubic", padding_mode="reflection", align_corners=False)
    return out[:, 0]


def outlier_target(x1, xc, threshold=0.2, test=None):
    """x1, xc [H, W]: x1 with the pixels of `test` (x1 if None) that differ from their 8-neighbour mean m
    by more than threshold * m replaced by xc (reflect padding)."""
    t = x1 if test is None else test
    H, W = t.shape
    p = F.pad(t[None, None], (1, 1, 1, 1), mode="reflect")
    patches = F.unfold(p, kernel_size=3)[0]              # [9, H*W]
    neigh = torch.cat([patches[:4], patches[5:]], dim=0).mean(dim=0).reshape(H, W)
    mask = (t - neigh).abs() > threshold * neigh
    return torch.where(mask, xc, x1), int(mask.sum())


def tw_fuse(x1, x, r):
    """TW(r) = r x1 + (1 - r) sum_t w_t x_t, w_t = r^|t-4| / sum; r scalar or [H, W]."""
    d = torch.tensor([abs(t - CENTRE_TIME) for t in range(9)], dtype=torch.float32).reshape(9, 1, 1)
    r = torch.as_tensor(r, dtype=torch.float32)
    wts = r ** d if r.dim() == 0 else r[None] ** d
    wts = wts / wts.sum(dim=0, keepdim=True)
    return r * x1 + (1 - r) * (wts * x).sum(dim=0)


def box_mean(a, k):
    """Mean over k x k windows of a [H, W] float64 array, edges reflected (-1 -> 1)."""
    t = torch.as_tensor(a, dtype=torch.float64)[None, None]
    return F.avg_pool2d(F.pad(t, (k // 2,) * 4, mode="reflect"), k, stride=1)[0, 0].numpy()


def adaptive_r(x, window=91, kappa=2.5, smooth=1, order=ORDER, compensate=False, blur_weight=1.0):
    """recon/motion_adaptive.h in numpy: x [9, H, W] (X_t in time order) -> r [H, W]. Per pixel a line
    through X_t over t (slope g, residual variance s2 with 7 degrees of freedom), G = box(g^2) less kappa
    box(s2) / 60, S2 = box(s2); r minimises r^2 (tau - 4)^2 G + b (1 - r)^2 S2 (sum w^2 - w_tau^2) over
    r = 0, 0.05 .. 1 (ties to the larger r), tau the pixel's exposure time, b the blur weight; then
    box-smoothed over the pixels not of the central exposure. With compensate, returns (r, c): the fit also
    has the centred quadratic p2(t) = (t - 4)^2 - 20/3 (coefficient q; s2 then has 6 degrees of freedom),
    Q = box(q^2) less kappa S2 / 308, a = Gm / box(g^2), aq = Qm / box(q^2), c = (tau - 4) a g +
    (tau - 4)^2 aq q, and r minimises r^2 (tau - 4)^2 Gm (1 - a) + (r (tau - 4)^2 + (1 - r) sum w (t - 4)^2)^2
    Qm (1 - aq) + b (1 - r)^2 S2 (...)."""
    x = np.asarray(x, np.float64)
    _, H, W = x.shape
    tc = (np.arange(9) - CENTRE_TIME).reshape(9, 1, 1)
    p2 = tc ** 2 - 60.0 / 9.0
    g = (tc * x).sum(0) / 60.0
    q = (p2 * x).sum(0) / 308.0 if compensate else np.zeros_like(g)
    if compensate:
        s2 = ((x - x.mean(0) - tc * g - p2 * q) ** 2).sum(0) / 6.0
    else:
        s2 = ((x - x.mean(0) - tc * g) ** 2).sum(0) / 7.0
    S = box_mean(s2, window)
    Gw = box_mean(g * g, window)
    G = np.maximum(Gw - kappa * S / 60.0, 0)
    Q = np.zeros_like(G)
    tau_of_phase = np.zeros(9, int)
    for t, k in enumerate(order):
        tau_of_phase[k] = t
    tau = tau_of_phase[(np.arange(H)[:, None] % 3) * 3 + np.arange(W)[None, :] % 3]
    if compensate:
        Qw = box_mean(q * q, window)
        Q = np.maximum(Qw - kappa * S / 308.0, 0)
        a = np.where(Gw > 0, G / np.where(Gw > 0, Gw, 1), 0)
        aq = np.where(Qw > 0, Q / np.where(Qw > 0, Qw, 1), 0)
        c = (tau - CENTRE_TIME) * a * g + (tau - CENTRE_TIME) ** 2 * aq * q
        G, Q = G * (1 - a), Q * (1 - aq)
    d = np.abs(np.arange(9) - CENTRE_TIME)
    best_m, best_r = None, None
    for k in range(20, -1, -1):
        r = k / 20
        w = r ** d
        w = w / w.sum()
        bias = r * (tau - CENTRE_TIME) ** 2 + (1 - r) * (w * d ** 2).sum()
        m = (r * r * (tau - CENTRE_TIME) ** 2 * G + bias ** 2 * Q
             + blur_weight * (1 - r) ** 2 * S * ((w ** 2).sum() - w[tau] ** 2))
        if best_m is None:
            best_m, best_r = m, np.full((H, W), r)
        else:
            better = m < best_m
            best_m, best_r = np.where(better, m, best_m), np.where(better, r, best_r)
    if smooth > 1:  # averaged over the pixels not of the central exposure (theirs is any r)
        m = (tau != CENTRE_TIME).astype(np.float64)
        best_r = np.clip(box_mean(best_r * m, smooth) / box_mean(m, smooth), 0, 1)
    return (best_r, c) if compensate else best_r


def lattice_compensation(x, window=91, kappa=5.0, order=ORDER):
    """recon/motion_compensated.h in numpy: c [H, W] from x [9, H, W] (X_t in time order), the gains' statistics
    (g^2, q^2, s2 of the second-order fit) sampled at pixel (3p + p % 3, 3q + q % 3) of each lenslet (p, q),
    box-averaged over 2 ((window // 2) // 3) + 1 lenslets (at most what reflects once), and each lenslet's
    gains applied to its nine pixels with their own g and q."""
    x = np.asarray(x, np.float64)
    _, H, W = x.shape
    h, w = H // 3, W // 3
    tc = (np.arange(9) - CENTRE_TIME).reshape(9, 1, 1)
    p2 = tc ** 2 - 60.0 / 9.0
    g = (tc * x).sum(0) / 60.0
    q = (p2 * x).sum(0) / 308.0
    s2 = ((x - x.mean(0) - tc * g - p2 * q) ** 2).sum(0) / 6.0
    ys = 3 * np.arange(h) + np.arange(h) % 3
    xs = 3 * np.arange(w) + np.arange(w) % 3
    sub = np.ix_(ys, xs)
    half = min(window // 2 // 3, min(h, w) - 2)
    box = (lambda a: box_mean(a, 2 * half + 1)) if half > 0 else (lambda a: a)
    Gw, S, Qw = box(g[sub] ** 2), box(s2[sub]), box(q[sub] ** 2)
    a = np.where(Gw > 0, np.maximum(Gw - kappa * S / 60.0, 0) / np.where(Gw > 0, Gw, 1), 0)
    aq = np.where(Qw > 0, np.maximum(Qw - kappa * S / 308.0, 0) / np.where(Qw > 0, Qw, 1), 0)
    a, aq = np.kron(a, np.ones((3, 3))), np.kron(aq, np.ones((3, 3)))
    tau_of_phase = np.zeros(9, int)
    for t, k in enumerate(order):
        tau_of_phase[k] = t
    tau = tau_of_phase[(np.arange(H)[:, None] % 3) * 3 + np.arange(W)[None, :] % 3]
    return (tau - CENTRE_TIME) * a * g + (tau - CENTRE_TIME) ** 2 * aq * q


def flow_velocity(x, window=61, gate=400.0):
    """Steps 1 and 2 of recon/motion_flow.h: x [9, H, W] -> the gated velocity (vy, vx), grad M (My, Mx), the
    slope g and the boxed residual variance box(s2)."""
    x = np.asarray(x, np.float64)
    tc = (np.arange(9) - CENTRE_TIME).reshape(9, 1, 1)
    M = x.mean(0)
    g = (tc * x).sum(0) / 60.0
    s2 = ((x - M - tc * g) ** 2).sum(0) / 7.0
    My, Mx = np.gradient(M)
    A, B, C = box_mean(Mx * Mx, window), box_mean(Mx * My, window), box_mean(My * My, window)
    bx, by = box_mean(Mx * g, window), box_mean(My * g, window)
    tr = A + C
    A, C = A + 1e-3 * tr, C + 1e-3 * tr
    det = A * C - B * B
    ok = (tr > 0) & (det > 0)
    sdet = np.where(ok, det, 1)
    vx = np.where(ok, -(C * bx - B * by) / sdet, 0)
    vy = np.where(ok, -(A * by - B * bx) / sdet, 0)
    fast = ~(vx * vx + vy * vy <= 4.0)  # above 2 pixels per exposure: dropped
    vx, vy = np.where(fast, 0, vx), np.where(fast, 0, vy)
    ev = box_mean((vx * Mx + vy * My) ** 2, window)
    S2 = box_mean(s2, window)
    floor = S2 / 60.0 + (1e-6 * M) ** 2  # and float rounding
    H, W = M.shape
    h = window // 2
    rows = np.minimum(np.arange(H) + h, H - 1) - np.maximum(np.arange(H) - h, 0) + 1
    cols = np.minimum(np.arange(W) + h, W - 1) - np.maximum(np.arange(W) - h, 0) + 1
    area = rows[:, None] * cols[None, :]  # the distinct pixels under the reflected window
    z = np.where(floor > 0, area * ev / np.where(floor > 0, floor, 1), np.where(ev > 0, np.inf, 0))
    gate_v = np.clip((z - gate) / (2 * gate), 0, 1)
    return gate_v * vy, gate_v * vx, My, Mx, g, S2


def flow_compensation(view, x, window=61, gate=400.0, lam=0.1, iterations=2, order=ORDER):
    """recon/motion_flow.h in torch/numpy: view [H, W], x [9, H, W] (X_t in time order) -> (the flow-compensated
    view [H, W], vy, vx). The velocity from the boxed Lucas-Kanade system on the slope g = sum (t - 4) X_t / 60
    against grad M (numpy.gradient of the temporal mean), gated by z = window^2 box((v.grad M)^2) / (box(s2) / 60);
    then conjugate gradients on |D (W S - raw)|^2 + lam |S - S1|^2 from the first-order S1, D the samples inside
    the view, W the bicubic sampling at
    p - (tau - 4) v written with grid_sample and its adjoint taken by autograd (independent of the C tap table)."""
    view = np.asarray(view, np.float64)
    H, W = view.shape
    vy, vx, My, Mx, _, _ = flow_velocity(x, window, gate)
    if not (vy.any() or vx.any()):
        return view.copy(), vy, vx
    tau_of_phase = np.zeros(9, int)
    for t, k in enumerate(order):
        tau_of_phase[k] = t
    d = tau_of_phase[(np.arange(H)[:, None] % 3) * 3 + np.arange(W)[None, :] % 3] - CENTRE_TIME
    s1 = view + d * (vx * Mx + vy * My)
    yy, xx = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    sy, sx = yy - d * vy, xx - d * vx
    grid = torch.from_numpy(np.stack([(2 * sx + 1) / W - 1, (2 * sy + 1) / H - 1], -1)[None])
    inside = torch.from_numpy(((sy >= 0) & (sy <= H - 1) & (sx >= 0) & (sx <= W - 1)).astype(np.float64))

    def warp(s):  # D W s: the samples falling outside the view carry no equation
        return inside * F.grid_sample(s[None, None], grid, mode="bicubic", padding_mode="reflection",
                                      align_corners=False)[0, 0]

    def adjoint(r):
        s = torch.zeros((H, W), dtype=torch.float64, requires_grad=True)
        (gr,) = torch.autograd.grad((warp(s) * r).sum(), s)
        return gr

    raw, sol = torch.from_numpy(view), torch.from_numpy(s1)
    res = adjoint(raw - warp(sol))
    p = res.clone()
    rs = float((res * res).sum())
    for _ in range(iterations):
        if rs <= 0:
            break
        ap = adjoint(warp(p)) + lam * p
        pap = float((p * ap).sum())
        if pap <= 0:
            break
        alpha = rs / pap
        sol, res = sol + alpha * p, res - alpha * ap
        rs_next = float((res * res).sum())
        p = res + (rs_next / rs) * p
        rs = rs_next
    return sol.numpy(), vy, vx


def view_range(view):
    """The 5 % and 99 % quantiles of the centre-phase sub-image (numpy 'linear', in float64)."""
    c = np.asarray(view, dtype=np.float64)[1::3, 1::3]
    return np.float32(np.quantile(c, 0.05)), np.float32(np.quantile(c, 0.99))


def range_scale(lo, hi):
    rng = float(hi) - float(lo)
    return 1.0 / rng if rng > 1e-6 * max(abs(float(hi)), 1.0) else 0.0


def make_sample(view, order=ORDER, threshold=0.2):
    """The training sample of a view [3h, 3w] (numpy) as recon/twnet_train.c builds it."""
    lo, hi = view_range(view)
    scale = range_scale(lo, hi)
    x1 = torch.from_numpy(((np.asarray(view, np.float64) - float(lo)) * scale).astype(np.float32))
    phases = F.relu(split_phases(x1))
    x = shift_cubic(x1, order)
    # The relative test runs on the view as measured (camera units), the substitution in normalised units.
    target, n_out = outlier_target(x1, x[CENTRE_TIME], threshold, test=torch.from_numpy(np.asarray(view, np.float32)))
    return {"x1": x1, "phases": phases, "x": x, "target": target, "outliers": n_out}


def loss_fn(model, sample, lam):
    r = model(sample["phases"][None])[0, 0]
    tw = tw_fuse(sample["x1"], sample["x"], r)
    mse = ((tw - sample["target"]) ** 2).mean()
    reg = (-torch.log(r)).mean()
    return mse + lam * reg, mse, reg, r
