"""`slfm recon --method serenet` end to end: views TIFF (all nnum^2 pages or the 49 selected), c.json,
a PyTorch-made model converted by tools/convert_checkpoint.py; the volume equals the PyTorch reference
pipeline; untrained models are refused unless --allow-untrained; clear errors for bad input."""
import json
import os
import subprocess
import tempfile

import numpy as np
import pytest
import tifffile
import torch

import serenet_torch_ref as ref

SLFM = os.environ.get("SLFM_BIN")
VIEWS = None


def spiral_views():
    global VIEWS
    if VIEWS is None:
        out = subprocess.run([SLFM, "optics", "--preset", "63x-1.4", "--views"], check=True, capture_output=True,
                             text=True).stdout.strip().splitlines()[-1]
        VIEWS = [int(x) for x in out.split()]
    return VIEWS


@pytest.fixture(scope="module")
def setup():
    d = tempfile.mkdtemp(prefix="slfm-recon-")
    torch.manual_seed(99)
    net = ref.SeReNet(49).eval()
    pth = os.path.join(d, "ck.pth")
    ref.save_checkpoint(net, pth, True)
    ref.convert(pth, os.path.join(d, "untrained.safetensors"), "no")
    ref.convert(pth, os.path.join(d, "trained.safetensors"), "yes")
    views = spiral_views()
    D, H, W = 7, 12, 10
    rng = np.random.default_rng(3)
    # Centroids in volume pixels (c.json), growing with depth like real ones.
    z = np.linspace(-1.2, 1.2, D)
    shift_vol = np.zeros((49, D, 2))
    for k, idx in enumerate(views):
        u, v = idx // 13 - 6, idx % 13 - 6
        shift_vol[k, :, 0] = z * u * 2.0 + rng.uniform(-0.2, 0.2, D)
        shift_vol[k, :, 1] = z * v * 2.0 + rng.uniform(-0.2, 0.2, D)
    cj = {"views": [{"u": i // 13 - 6, "v": i % 13 - 6, "index": i} for i in views], "z_um": list(z * 5),
          "shift_px": shift_vol.tolist(), "nnum": 13, "scan": 3, "volume_pixel_um": 0.1221}
    with open(os.path.join(d, "c.json"), "w") as f:
        json.dump(cj, f)
    full = rng.uniform(90, 1200, (169, H, W)).astype(np.float32)
    tifffile.imwrite(os.path.join(d, "all.tif"), full, photometric="minisblack")
    sel = full[views]
    tifffile.imwrite(os.path.join(d, "sel.tif"), sel, photometric="minisblack")
    with torch.no_grad():
        want = ref.reconstruct(net, torch.from_numpy(sel), torch.from_numpy((shift_vol * 3 / 13).astype(np.float32))).numpy()
    return d, want


def recon(d, *extra, check=True):
    return subprocess.run([SLFM, "recon", "--method", "serenet", "--centroids", os.path.join(d, "c.json"), "-q"] +
                          list(extra), capture_output=True, text=True, check=check)


@pytest.mark.parametrize("views_file", ["all.tif", "sel.tif"])
def test_recon_matches_torch(setup, views_file):
    d, want = setup
    out = os.path.join(d, "vol_" + views_file)
    recon(d, "--model", os.path.join(d, "trained.safetensors"), os.path.join(d, views_file), "-o", out)
    with tifffile.TiffFile(out) as t:
        got = t.asarray()
        meta = json.loads(t.pages[0].description)
    assert got.dtype == np.float32 and got.shape == want.shape == (7, 52, 43)
    assert ref.rel_max_err(got, want) < 1e-4
    assert meta["axes"] == "ZYX" and meta["method"] == "serenet" and meta["model_trained"] is True
    assert len(meta["z_um"]) == 7


def test_untrained_model_is_refused(setup):
    d, want = setup
    args = ["--model", os.path.join(d, "untrained.safetensors"), os.path.join(d, "sel.tif"), "-o", os.path.join(d, "u.tif")]
    r = recon(d, *args, check=False)
    assert r.returncode == 1 and "not marked as trained" in r.stderr
    assert not os.path.exists(os.path.join(d, "u.tif"))
    r = recon(d, *args, "--allow-untrained")
    assert "NOT a reconstruction" in r.stderr
    assert ref.rel_max_err(tifffile.imread(os.path.join(d, "u.tif")), want) < 1e-4


def test_patched_cli_equals_whole(setup):
    d, want = setup
    out = os.path.join(d, "p.tif")
    recon(d, "--model", os.path.join(d, "trained.safetensors"), "--patch", "7", "--overlap", "2",
          os.path.join(d, "sel.tif"), "-o", out)
    assert ref.rel_max_err(tifffile.imread(out), want) < 1e-4


@pytest.mark.parametrize("extra,needle", [
    (["--predao"], "--predao is not available yet"),
    (["--psf", "x.tif"], "give exactly one of"),
])
def test_cli_errors(setup, extra, needle):
    d, _ = setup
    r = recon(d, "--model", os.path.join(d, "trained.safetensors"), *extra, os.path.join(d, "sel.tif"), "-o",
              os.path.join(d, "e.tif"), check=False)
    assert r.returncode != 0 and needle in r.stderr, r.stderr


def test_wrong_page_count_and_nan(setup):
    d, _ = setup
    bad = os.path.join(d, "bad.tif")
    tifffile.imwrite(bad, np.ones((50, 12, 10), np.float32), photometric="minisblack")
    r = recon(d, "--model", os.path.join(d, "trained.safetensors"), bad, "-o", os.path.join(d, "e.tif"), check=False)
    assert r.returncode == 1 and "50 pages" in r.stderr
    nan = np.ones((49, 12, 10), np.float32)
    nan[5, 1, 2] = np.nan
    tifffile.imwrite(bad, nan, photometric="minisblack")
    r = recon(d, "--model", os.path.join(d, "trained.safetensors"), bad, "-o", os.path.join(d, "e.tif"), check=False)
    assert r.returncode == 1 and "non-finite" in r.stderr and "(1, 2)" in r.stderr


def test_other_methods_are_not_available_yet(setup):
    d, _ = setup
    r = subprocess.run([SLFM, "recon", "--method", "fserenet", os.path.join(d, "sel.tif"), "-o", os.path.join(d, "e.tif")],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "not available yet" in r.stderr


def test_psf_and_its_centroid_table_give_the_same_volume(setup):
    """`slfm psf --preset test` writes psf.tif and c.json; --psf and --centroids must agree, and both equal
    the PyTorch pipeline fed with that table's shifts."""
    d, _ = setup
    psf, cj = os.path.join(d, "psf.tif"), os.path.join(d, "tc.json")
    subprocess.run([SLFM, "psf", "--preset", "test", "-o", psf, "--centroids", cj, "-q"], check=True,
                   capture_output=True)
    model = os.path.join(d, "trained.safetensors")
    sel = os.path.join(d, "sel.tif")
    a, b = os.path.join(d, "from_psf.tif"), os.path.join(d, "from_table.tif")
    for src, out in ((["--psf", psf], a), (["--centroids", cj], b)):
        subprocess.run([SLFM, "recon", "--method", "serenet", "--model", model, *src, "-q", sel, "-o", out],
                       check=True, capture_output=True, text=True)
    va, vb = tifffile.imread(a), tifffile.imread(b)
    table = json.load(open(cj))
    assert va.shape == vb.shape == (len(table["z_um"]), 52, 43)
    assert np.array_equal(va, vb)
    shift = np.asarray(table["shift_px"], np.float32) * 3 / 13
    net = ref.SeReNet(49).eval()
    net.load_state_dict(torch.load(os.path.join(d, "ck.pth"))["model"]["sd"])
    with torch.no_grad():
        want = ref.reconstruct(net, torch.from_numpy(tifffile.imread(sel)), torch.from_numpy(shift)).numpy()
    assert ref.rel_max_err(va, want) < 1e-4
