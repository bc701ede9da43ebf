"""`slfm recon --method serenet` end to end: views TIFF (all nnum^2 pages or the 49 selected), c.json,
a PyTorch-made model converted by tools/convert_checkpoint.py; the volume equals the PyTorch reference
pipeline; the volume is an OME-TIFF with voxel sizes and the method's metadata (as for RL); --predao equals
slfm predao followed by the network; untrained models are refused unless --allow-untrained; clear errors for
bad input."""
import json
import os
import shutil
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
    shift = torch.from_numpy((shift_vol * 3 / 13).astype(np.float32))
    with torch.no_grad():
        # slfm recon's default depth margin is 6 planes (recon/serenet.h); the published network has none.
        want = ref.reconstruct(net, torch.from_numpy(sel), shift, margin=6).numpy()
        for m in (0, 2):  # for test_depth_margin_against_torch
            np.save(os.path.join(d, f"want{m}.npy"), ref.reconstruct(net, torch.from_numpy(sel), shift, margin=m).numpy())
    yield d, want
    shutil.rmtree(d, ignore_errors=True)


# The views here are uniform noise, a scene with nothing in it, which depth and tile skipping (issue 9)
# would rightly write as background: these tests check the network itself, so they model everything.
FULL = ["--full-depth", "--no-skip-tiles"]


def ome_metadata(path):
    """(volume, OME Pixels attributes, the slfm/reconstruction MapAnnotation's JSON) of an OME-TIFF."""
    with tifffile.TiffFile(path) as tf:
        assert tf.is_ome
        vol = tf.asarray()
        o = tifffile.xml2dict(tf.ome_metadata)["OME"]
    mapann = o["StructuredAnnotations"]["MapAnnotation"]
    assert mapann["Namespace"] == "slfm/reconstruction"
    m = mapann["Value"]["M"]
    ann = {e["K"]: e["value"] for e in (m if isinstance(m, list) else [m])}
    return vol, o["Image"]["Pixels"], json.loads(ann["json"])


def recon(d, *extra, check=True):
    return subprocess.run([SLFM, "recon", "--method", "serenet", "--centroids", os.path.join(d, "c.json"), "-q"] + FULL +
                          list(extra), capture_output=True, text=True, check=check)


@pytest.mark.parametrize("views_file", ["all.tif", "sel.tif"])
def test_recon_matches_torch(setup, views_file):
    d, want = setup
    out = os.path.join(d, "vol_" + views_file + ".ome.tif")
    recon(d, "--model", os.path.join(d, "trained.safetensors"), os.path.join(d, views_file), "-o", out)
    got, pixels, meta = ome_metadata(out)
    assert got.dtype == np.float32 and got.shape == want.shape == (7, 52, 43)
    assert ref.rel_max_err(got, want) < 1e-4
    assert pixels["DimensionOrder"] == "XYZCT" and pixels["SizeZ"] == 7
    assert pixels["PhysicalSizeX"] == pytest.approx(0.1221) and pixels["PhysicalSizeZ"] == pytest.approx(0.4 * 5)
    assert meta["axes"] == "ZYX" and meta["method"] == "serenet" and meta["model_trained"] is True
    assert len(meta["z_um"]) == 7 and meta["predao"] is False and meta["depth_margin_planes"] == 6
    assert meta["convolutions"] == "float32"


def test_depth_margin_against_torch(setup):
    """--depth-margin N runs the network over N planes beyond each end, the shifts extended linearly, and
    crops them (against PyTorch over the same extended table); 0 is the published network exactly; the
    default (6) is not 0; the metadata says which; bad values are refused."""
    d, want6 = setup
    model, sel = os.path.join(d, "trained.safetensors"), os.path.join(d, "sel.tif")
    for m in (0, 2):
        out = os.path.join(d, f"margin{m}.ome.tif")
        recon(d, "--model", model, "--depth-margin", str(m), sel, "-o", out)
        got, _, meta = ome_metadata(out)
        assert meta["depth_margin_planes"] == m
        assert ref.rel_max_err(got, np.load(os.path.join(d, f"want{m}.npy"))) < 1e-4, m
    # The margin changes the end planes (random weights here, so only that they differ).
    assert ref.rel_max_err(want6, np.load(os.path.join(d, "want0.npy"))) > 1e-3
    for bad in ("-1", "1001"):
        r = recon(d, "--model", model, "--depth-margin", bad, sel, "-o", os.path.join(d, "bad.tif"), check=False)
        assert r.returncode == 2 and "--depth-margin" in r.stderr
        assert not os.path.exists(os.path.join(d, "bad.tif"))


def test_recon_bf16_against_torch(setup):
    """--bf16: the same network with bfloat16 convolutions stays near PyTorch's float32 volume (the
    rounding compounds over nine layers: ~1e-2 of the peak), differs from it (bf16 really ran), and says so
    in the metadata; CPUs without AVX-512 BF16 get a clear refusal and no file."""
    d, _ = setup
    # Without the depth margin: with it the random network's output peaks at 1.5 instead of 6.9, and the
    # same rounding is a larger fraction of that peak (0.077); the margin is not what this test is about.
    want = np.load(os.path.join(d, "want0.npy"))
    out = os.path.join(d, "vol_bf16.ome.tif")
    r = recon(d, "--model", os.path.join(d, "trained.safetensors"), "--bf16", "--depth-margin", "0",
              os.path.join(d, "sel.tif"), "-o", out, check=False)
    flags = open("/proc/cpuinfo").read()
    if " avx512_bf16" not in flags or " avx512bw" not in flags:
        assert r.returncode == 1 and "--bf16" in r.stderr and "AVX-512 BF16" in r.stderr
        assert not os.path.exists(out)
        pytest.skip("no AVX-512 BF16 on this CPU")
    assert r.returncode == 0, r.stderr
    got, _, meta = ome_metadata(out)
    assert got.shape == want.shape
    err = ref.rel_max_err(got, want)
    assert 1e-6 < err < 3e-2, err
    assert meta["convolutions"] == "bfloat16 (convs 1-8), float32 (conv 9)"


def test_imagej_and_uint16_outputs(setup):
    d, want = setup
    model, sel = os.path.join(d, "trained.safetensors"), os.path.join(d, "sel.tif")
    ij, u16 = os.path.join(d, "ij.tif"), os.path.join(d, "u16.ome.tif")
    recon(d, "--model", model, "--format", "imagej", sel, "-o", ij)
    with tifffile.TiffFile(ij) as tf:
        assert tf.is_imagej and tf.imagej_metadata["slices"] == 7
        assert ref.rel_max_err(tf.asarray(), want) < 1e-4
    recon(d, "--model", model, "--uint16", sel, "-o", u16)
    with tifffile.TiffFile(u16) as tf:
        assert tf.is_ome and tf.pages[0].dtype == np.uint16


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
    (["--psf", "x.tif"], "give exactly one of"),
    (["--predao-shifts", "s.json"], "--predao-shifts needs --predao"),
    (["--format", "png"], "--format 'png'"),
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


def test_fserenet_needs_a_model_and_unknown_methods_are_refused(setup):
    d, _ = setup
    r = subprocess.run([SLFM, "recon", "--method", "fserenet", os.path.join(d, "sel.tif"), "-o", os.path.join(d, "e.tif")],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "--method fserenet needs --model" in r.stderr
    # A SeReNet model is not an F-SeReNet model.
    r = subprocess.run([SLFM, "recon", "--method", "fserenet", "--model", os.path.join(d, "trained.safetensors"), "--psf",
                        os.path.join(d, "psf.tif"), os.path.join(d, "sel.tif"), "-o", os.path.join(d, "e.tif")],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "not 'slfm-fserenet'" in r.stderr
    r = subprocess.run([SLFM, "recon", "--method", "nonsense", os.path.join(d, "sel.tif"), "-o", os.path.join(d, "e.tif")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "unknown --method" in r.stderr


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
        subprocess.run([SLFM, "recon", "--method", "serenet", "--model", model, *src, "-q", *FULL, sel, "-o", out],
                       check=True, capture_output=True, text=True)
    va, vb = tifffile.imread(a), tifffile.imread(b)
    table = json.load(open(cj))
    assert va.shape == vb.shape == (len(table["z_um"]), 52, 43)
    assert np.array_equal(va, vb)
    shift = np.asarray(table["shift_px"], np.float32) * 3 / 13
    net = ref.SeReNet(49).eval()
    net.load_state_dict(torch.load(os.path.join(d, "ck.pth"))["model"]["sd"])
    with torch.no_grad():
        want = ref.reconstruct(net, torch.from_numpy(tifffile.imread(sel)), torch.from_numpy(shift), margin=6).numpy()
    assert ref.rel_max_err(va, want) < 1e-4


def test_predao_equals_predao_then_network(setup):
    """--predao corrects the model's channels exactly as `slfm predao` does (the same recon/predao.h stage),
    then runs the network: both paths give the same volume, and it differs from the uncorrected one.
    (Same volume to float rounding: preDAO's FFT plans are estimated here, SLFM_FFT_REPRODUCIBLE=1, because
    measured ones differ between processes in the last bits, which the network amplified past the
    tolerance in 2 of 2 runs once the depth margin added planes.)"""
    env = dict(os.environ, SLFM_FFT_REPRODUCIBLE="1")
    d, _ = setup
    psf, model, sel = os.path.join(d, "psf_pd.tif"), os.path.join(d, "trained.safetensors"), os.path.join(d, "sel.tif")
    subprocess.run([SLFM, "psf", "--preset", "test", "-o", psf, "-q"], check=True, capture_output=True, env=env)
    # A smooth texture with a per-view shift, so that preDAO has something to correct.
    rng = np.random.default_rng(11)
    yy, xx = np.mgrid[0:24, 0:21]
    views = np.empty((49, 24, 21), np.float32)
    for k in range(49):
        dy, dx = rng.uniform(-0.8, 0.8, 2)
        views[k] = 500 + 300 * np.sin((yy - dy) / 2.3) * np.cos((xx - dx) / 1.9) + 200 * np.sin((xx + yy - dx) / 3.1)
    lf = os.path.join(d, "pd_views.tif")
    tifffile.imwrite(lf, views, photometric="minisblack")
    corrected, shifts = os.path.join(d, "pd_corrected.tif"), os.path.join(d, "pd_shifts.json")
    r = subprocess.run([SLFM, "predao", "--psf", psf, lf, "-o", corrected], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    a, b, c = (os.path.join(d, n) for n in ("pd_a.ome.tif", "pd_b.ome.tif", "pd_c.ome.tif"))
    for args, out in (([corrected], a), (["--predao", "--predao-shifts", shifts, lf], b), ([lf], c)):
        r = subprocess.run([SLFM, "recon", "--method", "serenet", "--model", model, "--psf", psf, "-q", *FULL, *args,
                            "-o", out], capture_output=True, text=True, env=env)
        assert r.returncode == 0, r.stderr
    va, _, _ = ome_metadata(a)
    vb, _, mb = ome_metadata(b)
    vc, _, _ = ome_metadata(c)
    np.testing.assert_allclose(vb, va, rtol=0, atol=1e-5 * np.abs(va).max())
    assert mb["predao"] is True and "predao_defocus_per_u" in mb
    assert np.abs(vb - vc).max() > 1e-3 * np.abs(vc).max()
    s = json.load(open(shifts))
    assert len(s["views"]) == 49 and s["views"][0]["u"] == 0 and s["views"][0]["v"] == 0
    assert max(abs(x) for v in s["views"] for x in v["applied"]) > 0.05
    # --centroids c.json carries the views' (u, v) too: the same correction.
    cj = os.path.join(d, "pd_c.json")
    subprocess.run([SLFM, "psf", "--preset", "test", "-o", psf, "--centroids", cj, "-q"], check=True,
                   capture_output=True, env=env)
    e = os.path.join(d, "pd_e.ome.tif")
    r = subprocess.run([SLFM, "recon", "--method", "serenet", "--model", model, "--centroids", cj, "--predao", "-q", *FULL,
                        lf, "-o", e], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    np.testing.assert_allclose(ome_metadata(e)[0], vb, rtol=0, atol=1e-5 * np.abs(vb).max())
