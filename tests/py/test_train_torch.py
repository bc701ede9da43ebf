"""slfm's SeReNet trainer gradient against PyTorch 1.13 autograd (float64) of the same network, the same
projection and the same loss: every parameter tensor to 1e-3 of its largest gradient, for NLL-MPG (with
and without the Gaussian part), L1 and MSE, with the penalty active and not."""
import os
import subprocess
import tempfile

import numpy as np
import pytest
import torch

import serenet_torch_ref as ref
import train_torch_ref as tref

TOOL = os.environ.get("SLFM_TEST_TRAIN_TOOL")
NV, ND, P = 5, 5, 6
RADIUS = [2, 3, 4, 3, 2]
VIEWS = [4, 0, 2]


def run_case(loss, sigma, nonneg, final_bias, gain, seed):
    torch.manual_seed(seed)
    net = ref.SeReNet(NV).double()
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(2.0)
        net.fusion[18].bias.fill_(final_bias)  # moves conv 9's output b: the penalty and clamp act or not
    params = np.concatenate([p.detach().numpy().ravel() for p in net.parameters()]).astype(np.float32)
    tref.set_params(net, params)  # the float32-rounded weights both sides use
    rng = np.random.default_rng(seed)
    inp = rng.uniform(0, 60, (NV, P, P)).astype(np.float32)
    meas = (100 + rng.poisson(rng.uniform(30, 50, (NV, P, P)))).astype(np.float32)
    mu = 100.0
    with tempfile.TemporaryDirectory() as d:
        paths = {n: os.path.join(d, n + ".f32") for n in ("params", "input", "meas")}
        ref.write_f32(paths["params"], params)
        ref.write_f32(paths["input"], inp)
        ref.write_f32(paths["meas"], meas)
        subprocess.run([TOOL, "grad", str(NV), str(ND), ",".join(map(str, RADIUS)), "42", paths["params"],
                        paths["input"], paths["meas"], str(P), loss, str(mu), str(sigma), str(nonneg),
                        str(gain), ",".join(map(str, VIEWS)), d], check=True)
        kernels = tref.read_kernels(os.path.join(d, "kernels.f32"), NV, RADIUS)
        shift = torch.from_numpy(np.fromfile(os.path.join(d, "shift.f32"), "<f4").reshape(NV, ND, 2).astype(np.float64))
        c_loss = float(open(os.path.join(d, "loss.txt")).read())
        c_grad = np.fromfile(os.path.join(d, "grad.f32"), "<f4")
        c_vol = np.fromfile(os.path.join(d, "vol.f32"), "<f4")
        c_lam = np.fromfile(os.path.join(d, "lam.f32"), "<f4")
    total, vol, lam = tref.serenet_loss(net, torch.from_numpy(inp.astype(np.float64)),
                                        torch.from_numpy(meas.astype(np.float64)), shift, kernels, RADIUS, VIEWS,
                                        loss, mu, sigma, nonneg, gain)
    net.zero_grad()
    total.backward()
    assert ref.rel_max_err(c_vol, vol.detach().numpy().ravel()) < 1e-4
    assert ref.rel_max_err(c_lam, lam.detach().numpy().ravel()) < 1e-4
    assert abs(c_loss - float(total)) <= 1e-5 * abs(float(total)) + 1e-9
    g = tref.flat_grad(net)
    pos = 0
    for name, p in net.named_parameters():
        n = p.numel()
        e = ref.rel_max_err(c_grad[pos:pos + n], g[pos:pos + n])
        assert e < 1e-3, f"{loss} sigma {sigma} nonneg {nonneg}: {name}: relative max error {e:.3g}"
        pos += n
    return total


@pytest.mark.parametrize("loss,sigma,nonneg,final_bias,gain,seed", [
    ("nll-mpg", 2.0, 1000.0, 0.5, 1.0, 1),
    ("nll-mpg", 2.0, 1000.0, 0.005, 100.0, 7),  # the default output gain
    ("nll-mpg", 0.0, 1000.0, 0.5, 1.0, 2),      # the Poisson limit
    ("nll-mpg", 7.5, 0.0, 0.5, 1.0, 3),         # non-integer offsets t_k
    ("nll-mpg", 2.0, 1000.0, -0.2, 1.0, 4),     # much of b negative: the penalty and the clamp act
    ("l1", 2.0, 1000.0, 0.5, 1.0, 5),
    ("mse", 2.0, 10.0, 0.5, 1.0, 6),
])
def test_trainer_gradient_matches_torch_autograd(loss, sigma, nonneg, final_bias, gain, seed):
    run_case(loss, sigma, nonneg, final_bias, gain, seed)
