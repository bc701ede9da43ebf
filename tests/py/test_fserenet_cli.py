"""F-SeReNet end to end on the small `test` preset: `slfm train --finetune-axial --base M` writes a model
(the base's tensors unchanged, the head's trained) and a CSV log; `slfm recon --method fserenet` runs it;
`slfm bench trained --fserenet` scores it; the loader refuses broken files with one line naming them."""
import csv
import json
import math
import os
import struct
import subprocess

import numpy as np
import pytest
import tifffile

SLFM = os.environ["SLFM_BIN"]


def run(*args, check=True):
    r = subprocess.run([SLFM, *map(str, args)], capture_output=True, text=True, timeout=600)
    if check:
        assert r.returncode == 0, r.stderr
    return r


def read_st(path):
    raw = open(path, "rb").read()
    n = struct.unpack("<Q", raw[:8])[0]
    head = json.loads(raw[8:8 + n])
    data = raw[8 + n:]
    meta = head.pop("__metadata__", {})
    tensors = {k: np.frombuffer(data[v["data_offsets"][0]:v["data_offsets"][1]], "<f4").reshape(v["shape"])
               for k, v in head.items()}
    return tensors, meta


def write_st(path, tensors, meta):
    hdr, off, blobs = {}, 0, []
    for k, a in tensors.items():
        b = np.ascontiguousarray(a, "<f4").tobytes()
        hdr[k] = {"dtype": "F32", "shape": list(a.shape), "data_offsets": [off, off + len(b)]}
        off += len(b)
        blobs.append(b)
    hdr["__metadata__"] = meta
    h = json.dumps(hdr).encode()
    open(path, "wb").write(struct.pack("<Q", len(h)) + h + b"".join(blobs))


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("fserenet")
    psf = d / "psf.tif"
    run("psf", "--preset", "test", "-o", psf, "-q")
    base = d / "base.safetensors"
    run("train", "--psf", psf, "--simulate", "bubtub:1", "--sim-size", 48, "--patch", 8, "--views-per-step", 5,
        "--steps", 2, "--seed", 3, "-q", "-o", base)
    f = d / "f.safetensors"
    run("train", "--finetune-axial", "--base", base, "--psf", psf, "--volumes", 1, "--sim-size", 48, "--patch", 8,
        "--steps", 3, "--lr", "1e-3", "--seed", 5, "-q", "-o", f)
    return d, psf, base, f


def test_finetune_outputs(setup):
    d, psf, base, f = setup
    rows = list(csv.DictReader(open(d / "f.csv")))
    assert [int(r["step"]) for r in rows] == [1, 2, 3]
    assert all(np.isfinite(float(r["loss"])) for r in rows)
    bt, _ = read_st(base)
    ft, meta = read_st(f)
    assert meta["format"] == "slfm-fserenet" and meta["base"] == "base.safetensors" and meta["trained"] == "true"
    assert sorted(k for k in ft if k.startswith("axial.")) == sorted(
        f"axial.{i}.{p}" for i in range(6) for p in ("weight", "bias"))
    for k, v in bt.items():  # the base is frozen
        assert np.array_equal(ft[k], v), k
    assert ft["axial.3.weight"].shape == (8, 32, 3, 3, 3) and ft["axial.5.weight"].shape == (1, 8, 3, 3, 3)


def test_recon_fserenet(setup, tmp_path):
    d, psf, base, f = setup
    views = np.random.default_rng(1).uniform(90, 200, (169, 9, 9)).astype(np.float32)
    tifffile.imwrite(tmp_path / "views.tif", views, photometric="minisblack")
    run("recon", "--method", "fserenet", "--model", f, "--psf", psf, tmp_path / "views.tif", "-o", tmp_path / "v.tif", "-q")
    vol = tifffile.imread(tmp_path / "v.tif")
    assert vol.shape == (9, 39, 39) and np.isfinite(vol).all() and (vol >= 0).all()
    with tifffile.TiffFile(tmp_path / "v.tif") as t:  # OME-TIFF: the method's JSON in a MapAnnotation
        assert t.is_ome
        m = tifffile.xml2dict(t.ome_metadata)["OME"]["StructuredAnnotations"]["MapAnnotation"]["Value"]["M"]
    ann = {e["K"]: e["value"] for e in (m if isinstance(m, list) else [m])}
    meta = json.loads(ann["json"])
    assert meta["method"] == "fserenet" and meta["skipped"]["depths"]["enabled"] is False
    r = run("recon", "--method", "fserenet", "--model", f, "--psf", psf, "--patch", 5, tmp_path / "views.tif", "-o",
            tmp_path / "w.tif", check=False)
    assert r.returncode == 1 and "--patch" in r.stderr


def test_bench_trained_with_fserenet(setup):
    d, psf, base, f = setup
    out = d / "bench.json"
    run("bench", "trained", "--model", base, "--fserenet", f, "--psf", psf, "--size", 9, "--samples", "beads",
        "--photons", "200", "--json", out)
    rep = json.load(open(out))
    methods = sorted(x["method"] for x in rep["results"])
    assert methods == sorted(["serenet", "fserenet", "rl-1", "rl-3", "rl-10", "truth", "empty"])
    fs = [x for x in rep["results"] if x["method"] == "fserenet"][0]
    assert -1 <= fs["ms_ssim"] <= 1 and fs["seconds"] > 0 and "fwhm_axial_um" in fs
    assert "fserenet" in rep["mean"]


def test_loader_errors(setup, tmp_path):
    d, psf, base, f = setup
    tensors, meta = read_st(f)
    views = tmp_path / "views.tif"
    tifffile.imwrite(views, np.full((169, 9, 9), 120, np.float32), photometric="minisblack")

    def recon(model):
        return run("recon", "--method", "fserenet", "--model", model, "--psf", psf, views, "-o", tmp_path / "o.tif",
                   check=False)
    cases = {
        "missing": ({k: v for k, v in tensors.items() if k != "axial.2.bias"}, meta, "missing tensor 'axial.2.bias'"),
        "shape": ({**tensors, "axial.4.weight": np.zeros((8, 15, 3, 3, 3), np.float32)}, meta, "'axial.4.weight'"),
        "nan": ({**tensors, "axial.0.bias": np.full(8, np.nan, np.float32)}, meta, "not finite"),
        "extra": ({**tensors, "axial.6.bias": np.zeros(1, np.float32)}, meta, "axial."),
        "format": (tensors, {**meta, "format": "slfm-serenet"}, "not 'slfm-fserenet'"),
        "base": ({k: v for k, v in tensors.items() if k != "fusion.16.bias"}, meta, "fusion.16.bias"),
    }
    for name, (t, m, msg) in cases.items():
        p = tmp_path / f"{name}.safetensors"
        write_st(p, t, m)
        r = recon(p)
        assert r.returncode == 1 and msg in r.stderr and str(p) in r.stderr, (name, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1, (name, r.stderr)


def test_finetune_cosine_schedule(setup, tmp_path):
    """--lr-final: a cosine from --lr to it over the steps (the log's lr column against the formula);
    --lr-final equal to --lr is the constant run, byte for byte; a final rate above --lr is refused."""
    d, psf, base, f = setup
    common = ["--finetune-axial", "--base", base, "--psf", psf, "--volumes", 1, "--sim-size", 48, "--patch", 8,
              "--steps", 3, "--seed", 5, "-q"]
    run("train", *common, "--lr", "1e-3", "--lr-final", "1e-3", "-o", tmp_path / "same.safetensors")
    assert (tmp_path / "same.safetensors").read_bytes() == f.read_bytes()
    run("train", *common, "--lr", "1e-3", "--lr-final", "1e-4", "-o", tmp_path / "cos.safetensors")
    lrs = [float(r["lr"]) for r in csv.DictReader(open(tmp_path / "cos.csv"))]
    want = [1e-4 + 0.5 * (1e-3 - 1e-4) * (1 + math.cos(math.pi * s / 3)) for s in range(3)]
    assert np.allclose(lrs, want, rtol=1e-8), (lrs, want)
    assert [float(r["lr"]) for r in csv.DictReader(open(d / "f.csv"))] == [1e-3] * 3
    assert (tmp_path / "cos.safetensors").read_bytes() != f.read_bytes()
    r = run("train", *common, "--lr", "1e-4", "--lr-final", "1e-3", "-o", tmp_path / "x.safetensors", check=False)
    assert r.returncode == 2 and "--lr-final 0.001" in r.stderr
    assert not (tmp_path / "x.safetensors").exists()


def test_finetune_data_options(setup, tmp_path):
    """--sim-blur and --sim-depth-overhang reach the fine-tune's simulated data (other data, other head;
    the seed's blur range given explicitly changes nothing); bad values are refused naming the option."""
    d, psf, base, f = setup
    common = ["--finetune-axial", "--base", base, "--psf", psf, "--volumes", 1, "--sim-size", 48, "--patch", 8,
              "--steps", 3, "--lr", "1e-3", "--seed", 5, "-q"]
    run("train", *common, "--sim-blur", "0.5:3", "-o", tmp_path / "same.safetensors")
    assert (tmp_path / "same.safetensors").read_bytes() == f.read_bytes()
    for extra in (["--sim-blur", "0"], ["--sim-depth-overhang", "1"]):
        out = tmp_path / "other.safetensors"
        run("train", *common, *extra, "-o", out)
        assert out.read_bytes() != f.read_bytes(), extra
    for extra, code, why in [(["--sim-blur", "2:1"], 1, "--sim-blur '2:1'"),
                             (["--sim-depth-overhang", "-1"], 2, "--sim-depth-overhang -1"),
                             (["--simulate", "beads", "--sim-blur", "0:1"], 2, "--sim-blur only applies to --simulate bubtub")]:
        r = run("train", *common, *extra, "-o", tmp_path / "x.safetensors", check=False)
        assert r.returncode == code and why in r.stderr, (extra, r.stderr)
        assert not (tmp_path / "x.safetensors").exists()


def test_finetune_on_beads_and_bad_radius(setup, tmp_path):
    """--simulate beads --bead-radius: fine-tunes on small beads (a finite loss every step); a radius out
    of range is refused naming the option."""
    d, psf, base, f = setup
    out = tmp_path / "fb.safetensors"
    run("train", "--finetune-axial", "--base", base, "--psf", psf, "--simulate", "beads", "--bead-radius", 0.05,
        "--volumes", 1, "--sim-size", 48, "--patch", 8, "--steps", 2, "--seed", 6, "-q", "-o", out)
    rows = list(csv.DictReader(open(tmp_path / "fb.csv")))
    assert len(rows) == 2 and all(np.isfinite(float(r["loss"])) for r in rows)
    r = run("train", "--finetune-axial", "--base", base, "--psf", psf, "--simulate", "beads", "--bead-radius", 0,
            "-o", tmp_path / "x.safetensors", check=False)
    assert r.returncode == 2 and "--bead-radius 0" in r.stderr
    assert not (tmp_path / "x.safetensors").exists()
