"""`slfm train` and `slfm noise-estimate` end to end on the small `test` preset: the outputs (model,
checkpoint, CSV log, PNG curve), the model usable by `slfm recon`, resume == uninterrupted run (bytes),
SIGINT writing a checkpoint that resumes, training on stored light fields, the noise estimate from the
corner views of a simulated light field and from dark frames, and one-line errors."""
import csv
import json
import os
import signal
import subprocess
import time

import numpy as np
import pytest
import tifffile

SLFM = os.environ["SLFM_BIN"]


def run(*args, check=True, timeout=600):
    r = subprocess.run([SLFM, *map(str, args)], capture_output=True, text=True, timeout=timeout)
    if check:
        assert r.returncode == 0, r.stderr
    return r


@pytest.fixture(scope="module")
def psf(tmp_path_factory):
    d = tmp_path_factory.mktemp("psf")
    path = d / "psf.tif"
    run("psf", "--preset", "test", "-o", path, "--centroids", d / "c.json", "-q")
    return path


def train(psf, out, *extra):
    return run("train", "--psf", psf, "--simulate", "bubtub:2", "--sim-size", 48, "--patch", 8, "--views-per-step", 5,
               "--seed", 7, "-q", "-o", out, *extra)


def test_train_outputs_and_recon(psf, tmp_path):
    out = tmp_path / "m.safetensors"
    train(psf, out, "--steps", 3, "--checkpoint-every", 2)
    for name in ("m.safetensors", "m.ckpt.safetensors", "m.csv", "m.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    rows = list(csv.DictReader(open(tmp_path / "m.csv")))
    assert [int(r["step"]) for r in rows] == [1, 2, 3]
    for r in rows:
        assert np.isfinite(float(r["loss"])) and float(r["oracle_loss"]) > 0
        assert abs(float(r["loss"]) - float(r["data_loss"]) - float(r["nonneg_loss"])) < 1e-5 * abs(float(r["loss"])) + 1e-9
    with open(tmp_path / "m.png", "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    # The model is a trained SeReNet model for the test preset: slfm recon accepts it.
    views = np.random.default_rng(1).uniform(90, 200, (169, 9, 9)).astype(np.float32)
    tifffile.imwrite(tmp_path / "views.tif", views, photometric="minisblack")
    run("recon", "--method", "serenet", "--model", out, "--psf", psf, tmp_path / "views.tif", "-o", tmp_path / "vol.tif",
        "-q")
    vol = tifffile.imread(tmp_path / "vol.tif")
    assert vol.shape == (9, 39, 39) and np.isfinite(vol).all()


def test_resume_equals_uninterrupted_run(psf, tmp_path):
    a, b = tmp_path / "a.safetensors", tmp_path / "b.safetensors"
    train(psf, a, "--steps", 4)
    train(psf, b, "--steps", 2)
    run("train", "--resume", tmp_path / "b.ckpt.safetensors", "--steps", 4, "-q", "-o", b)
    assert a.read_bytes() == b.read_bytes()
    ra = list(csv.reader(open(tmp_path / "a.csv")))
    rb = list(csv.reader(open(tmp_path / "b.csv")))
    assert [r[:6] for r in ra] == [r[:6] for r in rb]  # the same losses, step by step (timings differ)


def test_depth_overhang_changes_the_data_and_survives_resume(psf, tmp_path):
    """--sim-depth-overhang places objects beyond the depth range's ends (sim/sample.h): other data, so other
    weights; the checkpoint records it, so a resumed run reproduces the uninterrupted one."""
    a, b, c = tmp_path / "a.safetensors", tmp_path / "b.safetensors", tmp_path / "c.safetensors"
    train(psf, a, "--steps", 3, "--sim-depth-overhang", 2)
    train(psf, c, "--steps", 3)
    assert a.read_bytes() != c.read_bytes()
    train(psf, b, "--steps", 2, "--sim-depth-overhang", 2)
    run("train", "--resume", tmp_path / "b.ckpt.safetensors", "--steps", 3, "-q", "-o", b)
    assert a.read_bytes() == b.read_bytes()
    r = run("train", "--resume", tmp_path / "b.ckpt.safetensors", "--sim-depth-overhang", 1, "--steps", 4, "-q",
            "-o", b, check=False)
    assert r.returncode == 2 and "--sim-depth-overhang cannot be combined with --resume" in r.stderr


def test_sim_blur_range_changes_the_data_and_survives_resume(psf, tmp_path):
    """--sim-blur LO:HI sets bubtub's blur factor range (sim/sample.h): the seed's 0.5:3 is the default, so
    giving it changes nothing; an unblurred range gives other data and other weights, and the checkpoint
    records it for resume."""
    d, a, b, c = (tmp_path / f"{n}.safetensors" for n in "dabc")
    train(psf, d, "--steps", 3)
    train(psf, a, "--steps", 3, "--sim-blur", "0.5:3")
    assert a.read_bytes() == d.read_bytes()
    train(psf, a, "--steps", 3, "--sim-blur", 0)
    assert a.read_bytes() != d.read_bytes()
    train(psf, b, "--steps", 2, "--sim-blur", 0)
    run("train", "--resume", tmp_path / "b.ckpt.safetensors", "--steps", 3, "-q", "-o", b)
    assert a.read_bytes() == b.read_bytes()
    for bad, why in [("1:0.5", "--sim-blur '1:0.5': need 0 <= LO <= HI"), ("-1", "need 0 <= LO <= HI"),
                     ("x", "expected LO:HI or a single value")]:
        r = run("train", "--psf", psf, "--simulate", "bubtub:2", "--sim-blur", bad, "-o", c, check=False)
        assert r.returncode == 1 and why in r.stderr, r.stderr
    r = run("train", "--psf", psf, "--simulate", "bubtub:2", "--sim-blur", "0:11", "--sim-size", 48, "--patch", 8,
            "-o", c, check=False)
    assert r.returncode == 1 and "bubtub blur range 0..11" in r.stderr, r.stderr
    r = run("train", "--psf", psf, "--simulate", "tubes:2", "--sim-blur", "0:1", "-o", c, check=False)
    assert r.returncode == 2 and "--sim-blur only applies to --simulate bubtub" in r.stderr
    r = run("train", "--psf", psf, "--data", tmp_path, "--sim-blur", "0:1", "-o", c, check=False)
    assert r.returncode == 2 and "--sim-blur only applies to --simulate bubtub" in r.stderr
    r = run("train", "--resume", tmp_path / "b.ckpt.safetensors", "--sim-blur", 0, "--steps", 4, "-q", "-o", b,
            check=False)
    assert r.returncode == 2 and "--sim-blur cannot be combined with --resume" in r.stderr


def test_sigint_checkpoints_and_resumes(psf, tmp_path):
    out = tmp_path / "s.safetensors"
    p = subprocess.Popen([SLFM, "train", "--psf", str(psf), "--simulate", "bubtub:1", "--sim-size", "48", "--patch",
                          "8", "--steps", "100000", "--checkpoint-every", "100000", "-o", str(out)],
                         stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    seen = ""
    while time.time() < deadline:
        line = p.stderr.readline()
        seen += line
        if line.startswith("step 2/"):
            break
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 130, seen + err
    assert "continue with --resume" in err
    ck = tmp_path / "s.ckpt.safetensors"
    steps = json.loads(ck.read_bytes()[8:8 + int.from_bytes(ck.read_bytes()[:8], "little")])["__metadata__"]["step"]
    assert int(steps) >= 2
    run("train", "--resume", ck, "--steps", int(steps) + 1, "-q", "-o", out)
    assert out.stat().st_size > 0


def test_train_on_stored_light_fields(psf, tmp_path):
    d = tmp_path / "data"
    d.mkdir()
    rng = np.random.default_rng(5)
    for i in range(2):
        tifffile.imwrite(d / f"lf{i}.tif", (100 + rng.poisson(20, (169, 12, 12))).astype(np.uint16), photometric="minisblack")
    run("train", "--psf", psf, "--data", d, "--patch", 8, "--steps", 2, "-q", "-o", tmp_path / "d.safetensors")
    rows = list(csv.DictReader(open(tmp_path / "d.csv")))
    assert len(rows) == 2 and rows[0]["oracle_loss"] == "nan"
    bad = tmp_path / "bad"
    bad.mkdir()
    tifffile.imwrite(bad / "x.tif", np.zeros((5, 12, 12), np.float32), photometric="minisblack")
    r = run("train", "--psf", psf, "--data", bad, "--patch", 8, "--steps", 1, "-o", tmp_path / "e.safetensors", check=False)
    assert r.returncode == 1 and "x.tif: 5 pages" in r.stderr


def test_noise_estimate_from_corner_views_and_dark_frames(tmp_path):
    cache = tmp_path / "cache"
    run("sim", "--preset", "test", "--sample", "beads", "--seed", 3, "--size", 24, "--read-offset", 100,
        "--read-noise", 2.5, "--psf-cache", cache, "-o", tmp_path / "sim")
    cfg = tmp_path / "train.json"
    cfg.write_text(json.dumps({"train": {"patch": 8}}))
    run("noise-estimate", tmp_path / "sim" / "views.tif", "-o", cfg)
    c = json.loads(cfg.read_text())
    assert c["train"] == {"patch": 8}  # kept
    # Rounded Gaussian read noise: sigma^2 + 1/12; a little light leaks into the corners.
    assert abs(c["noise"]["mu"] - 100) < 0.3 and abs(c["noise"]["sigma"] - 2.516) < 0.25, c
    rng = np.random.default_rng(2)
    dark = np.round(97 + 3 * rng.standard_normal((4, 64, 64))).astype(np.float32)
    dark[0, :3, :3] = 4000  # hot pixels
    tifffile.imwrite(tmp_path / "dark.tif", dark, photometric="minisblack")
    run("noise-estimate", "--dark", tmp_path / "dark.tif", "-o", cfg)
    n = json.loads(cfg.read_text())["noise"]
    assert abs(n["mu"] - 97) < 0.1 and abs(n["sigma"] - np.sqrt(9 + 1 / 12)) < 0.1 and n["kept"] < n["pixels"]
    r = run("noise-estimate", tmp_path / "dark.tif", check=False)
    assert r.returncode == 1 and "4 pages" in r.stderr


def tensors(path):
    """A safetensors file's float32 tensors (8-byte header length, JSON header, data)."""
    raw = path.read_bytes()
    n = int.from_bytes(raw[:8], "little")
    head = json.loads(raw[8:8 + n])
    return {k: np.frombuffer(raw[8 + n + v["data_offsets"][0]:8 + n + v["data_offsets"][1]], np.float32)
            for k, v in head.items() if k != "__metadata__"}


def test_init_model_starts_from_its_weights(psf, tmp_path):
    a, b, c = tmp_path / "a.safetensors", tmp_path / "b.safetensors", tmp_path / "c.safetensors"
    train(psf, a, "--steps", 3)
    # A new run (another patch size, a fresh optimiser) from a's weights: one step at a negligible rate
    # leaves them where they were; the same run without --init-model starts elsewhere.
    run("train", "--psf", psf, "--simulate", "bubtub:2", "--sim-size", 64, "--patch", 12, "--views-per-step", 5,
        "--seed", 9, "--steps", 1, "--lr", 1e-12, "--init-model", a, "-q", "-o", b)
    run("train", "--psf", psf, "--simulate", "bubtub:2", "--sim-size", 64, "--patch", 12, "--views-per-step", 5,
        "--seed", 9, "--steps", 1, "--lr", 1e-12, "-q", "-o", c)
    ta, tb, tc = tensors(a), tensors(b), tensors(c)
    assert ta.keys() == tb.keys()
    for k in ta:
        assert np.abs(ta[k] - tb[k]).max() < 1e-9, k
    assert max(np.abs(ta[k] - tc[k]).max() for k in ta) > 1e-3
    ck = json.loads(open(tmp_path / "c.ckpt.safetensors", "rb").read()[8:][:int.from_bytes(
        (tmp_path / "c.ckpt.safetensors").read_bytes()[:8], "little")])["__metadata__"]
    assert json.loads(ck["config"])["init"] == "default"
    # --init refocus is recorded in the checkpoint's configuration.
    run("train", "--psf", psf, "--simulate", "bubtub:2", "--sim-size", 48, "--patch", 8, "--views-per-step", 5,
        "--steps", 1, "--init", "refocus", "-q", "-o", tmp_path / "r.safetensors")
    raw = (tmp_path / "r.ckpt.safetensors").read_bytes()
    meta = json.loads(raw[8:8 + int.from_bytes(raw[:8], "little")])["__metadata__"]
    assert json.loads(meta["config"])["init"] == "refocus"


def test_errors(psf, tmp_path):
    r = run("train", "--psf", psf, "--simulate", "bubtub:2", "--init", "dirac", "-o", tmp_path / "x.safetensors",
            check=False)
    assert r.returncode == 2 and "--init 'dirac'" in r.stderr
    r = run("train", "--resume", "ck", "--init-model", "m.safetensors", "-o", tmp_path / "x.safetensors", check=False)
    assert r.returncode == 2 and "--init-model cannot be combined with --resume" in r.stderr
    r = run("train", "--psf", psf, "--simulate", "bubtub:2", "--init", "refocus", "--init-model", "m.safetensors",
            "-o", tmp_path / "x.safetensors", check=False)
    assert r.returncode == 2 and "exclude each other" in r.stderr
    r = run("train", "--psf", psf, "--simulate", "bubtub:2", "--init-model", tmp_path / "missing.safetensors",
            "-o", tmp_path / "x.safetensors", check=False)
    assert r.returncode == 1 and "missing.safetensors" in r.stderr
    r = run("train", "--psf", psf, "--simulate", "bubtub", "-o", tmp_path / "x.safetensors", "--resume", "ck",
            check=False)
    assert r.returncode == 2 and "--simulate cannot be combined with --resume" in r.stderr
    r = run("train", "--psf", psf, "-o", tmp_path / "x.safetensors", check=False)
    assert r.returncode == 2 and "exactly one of --data DIR and --simulate" in r.stderr
    r = run("train", "--psf", psf, "--data", tmp_path, "--sim-depth-overhang", 2, "-o", tmp_path / "x.safetensors",
            check=False)
    assert r.returncode == 2 and "--sim-depth-overhang 2: only applies to --simulate" in r.stderr
    r = run("train", "--psf", psf, "--simulate", "bubtub:2", "--sim-depth-overhang", -1, "-o",
            tmp_path / "x.safetensors", check=False)
    assert r.returncode == 2 and "--sim-depth-overhang -1: must be in [0, 1000] um" in r.stderr
    r = run("train", "--psf", psf, "--simulate", "pebbles", "-o", tmp_path / "x.safetensors", check=False)
    assert r.returncode == 1 and "pebbles" in r.stderr
    r = run("train", "--psf", psf, "--simulate", "bubtub:2", "--views-per-step", 50, "--patch", 8,
            "-o", tmp_path / "x.safetensors", check=False)
    assert r.returncode == 1 and "views_per_step 50" in r.stderr
    r = run("train", "--resume", tmp_path / "none.safetensors", "-o", tmp_path / "x.safetensors", check=False)
    assert r.returncode == 1 and "none.safetensors" in r.stderr
