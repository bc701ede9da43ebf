"""`slfm bench trained` end to end at a tiny size (the `test` preset, a 3-step model): the table and the
JSON report have every case and field, the values are in range, the ground truth scores as perfect,
and the summary figures (means, per-level means, speed ratio, MS-SSIM gap, targets) agree with the
per-case rows. Timings are only checked to be positive, never compared."""
import json
import math
import os
import subprocess

import pytest

SLFM = os.environ["SLFM_BIN"]


def run(*args, check=True):
    r = subprocess.run([SLFM, *map(str, args)], capture_output=True, text=True, timeout=600)
    if check:
        assert r.returncode == 0, r.stderr
    return r


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("bench")
    psf = d / "psf.tif"
    run("psf", "--preset", "test", "-o", psf, "-q")
    model = d / "m.safetensors"
    run("train", "--psf", psf, "--simulate", "bubtub:1", "--sim-size", 48, "--patch", 8, "--views-per-step", 5,
        "--steps", 3, "--seed", 3, "-q", "-o", model)
    return d, psf, model


def test_bench_trained_json(setup):
    d, psf, model = setup
    out = d / "bench.json"
    r = run("bench", "trained", "--model", model, "--psf", psf, "--size", 9, "--samples", "beads,tubes",
            "--photons", "20,2000", "--seed", 123, "--json", out)
    rep = json.load(open(out))
    assert rep["size"] == 9 and rep["seed"] == 123 and rep["cases"] == 4
    methods = ["serenet", "rl-1", "rl-3", "rl-10"]
    rows = rep["results"]
    # Every (sample, photons) case has the four methods and the all-zero floor ("empty"); beads also the
    # ground truth scored against itself.
    for sample in ("beads", "tubes"):
        for photons in (20, 2000):
            got = sorted(x["method"] for x in rows if x["sample"] == sample and x["photons"] == photons)
            assert got == sorted(methods + ["empty"] + (["truth"] if sample == "beads" else [])), (sample, photons, got)
    for x in rows:
        assert -1 <= x["ms_ssim"] <= 1 and math.isfinite(x["psnr_db"]), x
        assert -1 <= x["correlation"] <= 1, x
        if x["method"] == "truth":
            assert x["ms_ssim"] == pytest.approx(1, abs=1e-6) and x["psnr_db"] > 100
            assert x["correlation"] == pytest.approx(1, abs=1e-9)
        elif x["method"] == "empty":
            assert x["correlation"] == 0 and x["seconds"] == 0
        else:
            assert x["seconds"] > 0
        if x["sample"] == "beads":
            assert x["beads"] >= 0 and x["fwhm_lateral_um"] >= 0 and x["fwhm_axial_um"] >= 0
        else:
            assert "fwhm_lateral_um" not in x
    # The summaries are the rows' means.
    def mean(m, key, photons=None):
        v = [x[key] for x in rows if x["method"] == m and (photons is None or x["photons"] == photons)]
        return sum(v) / len(v)
    assert rep["mean"]["empty"]["ms_ssim"] == pytest.approx(mean("empty", "ms_ssim"), rel=1e-5)
    for m in methods:
        assert rep["mean"][m]["correlation"] == pytest.approx(mean(m, "correlation"), rel=1e-5, abs=1e-9)
        assert rep["mean"][m]["ms_ssim"] == pytest.approx(mean(m, "ms_ssim"), rel=1e-5)
        assert rep["mean"][m]["seconds"] == pytest.approx(mean(m, "seconds"), rel=1e-5)
    assert [lv["photons"] for lv in rep["levels"]] == [20, 2000]
    for lv in rep["levels"]:
        for m in methods:
            assert lv[m] == pytest.approx(mean(m, "ms_ssim", lv["photons"]), rel=1e-5)
    speed = mean("rl-10", "seconds") / mean("serenet", "seconds")
    gap = mean("rl-10", "ms_ssim") - mean("serenet", "ms_ssim")
    assert rep["speed_rl10_over_serenet"] == pytest.approx(speed, rel=1e-5)
    assert rep["ms_ssim_gap_rl10_minus_serenet"] == pytest.approx(gap, rel=1e-5, abs=1e-6)
    t = rep["targets"]
    assert t["50x_faster_than_rl10"] == (speed >= 50)
    assert t["within_0.05_of_rl10"] == (gap <= 0.05)
    assert t["serenet_ge_rl1_every_level"] == all(lv["serenet"] >= lv["rl-1"] for lv in rep["levels"])
    # The markdown table has one row per JSON row.
    table = [l for l in r.stdout.splitlines() if l.startswith("| ") and not l.startswith("| sample")]
    assert len(table) == len(rows)


def test_bench_trained_errors(setup, tmp_path):
    d, psf, model = setup
    r = run("bench", "trained", "--psf", psf, check=False)
    assert r.returncode == 2 and "need --model and --psf" in r.stderr
    r = run("bench", "trained", "--model", model, "--psf", psf, "--photons", "20,-3", check=False)
    assert r.returncode == 2 and "--photons" in r.stderr
    r = run("bench", "trained", "--model", model, "--psf", psf, "--samples", "beads,nonsense", check=False)
    assert r.returncode != 0 and "nonsense" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = run("bench", "trained", "--model", model, "--psf", psf, "--size", 10, check=False)
    assert r.returncode == 2 and "--size 10" in r.stderr and "multiple" in r.stderr
    r = run("bench", "trained", "--model", tmp_path / "missing.safetensors", "--psf", psf, check=False)
    assert r.returncode != 0 and "missing.safetensors" in r.stderr


def cpu_has_bf16():
    flags = open("/proc/cpuinfo").read()
    return " avx512_bf16" in flags and " avx512bw" in flags


def test_bench_trained_bf16(setup):
    """--bf16 adds serenet-bf16 rows beside serenet: scored like it, close to it (the same weights with
    bfloat16 convolutions), with its own speed ratio and targets from its own rows."""
    d, psf, model = setup
    out = d / "bench-bf16.json"
    r = run("bench", "trained", "--model", model, "--psf", psf, "--size", 9, "--samples", "tubes",
            "--photons", "200", "--seed", 124, "--bf16", "--json", out, check=False)
    if not cpu_has_bf16():
        assert r.returncode == 2 and "AVX-512 BF16" in r.stderr
        pytest.skip("no AVX-512 BF16 on this CPU")
    assert r.returncode == 0, r.stderr
    rep = json.load(open(out))
    rows = {x["method"]: x for x in rep["results"]}
    assert set(rows) == {"serenet", "serenet-bf16", "rl-1", "rl-3", "rl-10", "empty"}
    b, f = rows["serenet-bf16"], rows["serenet"]
    assert b["seconds"] > 0 and -1 <= b["ms_ssim"] <= 1
    assert abs(b["ms_ssim"] - f["ms_ssim"]) < 0.01 and abs(b["correlation"] - f["correlation"]) < 0.05, (b, f)
    assert rep["mean"]["serenet-bf16"]["ms_ssim"] == pytest.approx(b["ms_ssim"], rel=1e-5)
    assert rep["speed_rl10_over_serenet_bf16"] == pytest.approx(rows["rl-10"]["seconds"] / b["seconds"], rel=1e-5)
    t = rep["targets"]
    assert t["bf16_50x_faster_than_rl10"] == (rep["speed_rl10_over_serenet_bf16"] >= 50)
    assert t["bf16_ge_rl1_every_level"] == (b["ms_ssim"] >= rows["rl-1"]["ms_ssim"])
    assert "serenet-bf16:" in r.stdout


def test_bench_trained_save(setup, tmp_path):
    """--save writes the truth and every scored volume of every case; the saved volumes are the ones
    scored: their correlation with the saved truth is the JSON's, and a volume scaled by its least-squares
    factor has no further scale to gain."""
    import numpy as np
    import tifffile
    d, psf, model = setup
    out, save = tmp_path / "b.json", tmp_path / "vols"
    run("bench", "trained", "--model", model, "--psf", psf, "--size", 9, "--samples", "tubes",
        "--photons", "200", "--seed", 5, "--json", out, "--save", save)
    rep = json.load(open(out))
    truth = tifffile.imread(save / "tubes-200-truth.tif").astype(np.float64)
    assert truth.ndim == 3 and truth.max() > 0
    names = sorted(p.name for p in save.iterdir())
    assert names == sorted(f"tubes-200-{m}.tif" for m in ("truth", "serenet", "rl-1", "rl-3", "rl-10", "empty")), names
    for x in rep["results"]:
        v = tifffile.imread(save / f"tubes-200-{x['method']}.tif").astype(np.float64)
        assert v.shape == truth.shape
        if x["method"] == "empty":
            assert not v.any()
            continue
        r = np.corrcoef(v.ravel(), truth.ravel())[0, 1]
        assert r == pytest.approx(x["correlation"], abs=1e-5), x
        assert (v * truth).sum() / (v * v).sum() == pytest.approx(1, abs=1e-4), x


def test_bench_trained_depth_overhang(setup, tmp_path):
    """--depth-overhang draws the held-out samples with objects beyond the depth range's ends: the same seed
    gives another truth, the report records it, and a bad value is refused naming it."""
    import numpy as np
    import tifffile
    d, psf, model = setup
    truths = []
    for oh in (0, 2):
        save = tmp_path / f"oh{oh}"
        run("bench", "trained", "--model", model, "--psf", psf, "--size", 9, "--samples", "bubbles",
            "--photons", "200", "--seed", 5, "--depth-overhang", oh, "--json", tmp_path / f"oh{oh}.json", "--save", save)
        assert json.load(open(tmp_path / f"oh{oh}.json"))["depth_overhang_um"] == oh
        truths.append(tifffile.imread(save / "bubbles-200-truth.tif"))
    assert truths[0].shape == truths[1].shape and not np.array_equal(truths[0], truths[1])
    r = run("bench", "trained", "--model", model, "--psf", psf, "--depth-overhang", -1, check=False)
    assert r.returncode == 2 and "--depth-overhang -1: must be in [0, 1000] um" in r.stderr


def test_bench_trained_data_same_in_every_process(setup, tmp_path):
    """The held-out measurement is the same bytes in every process: at 27 measurement pixels the data
    projector's grid is large enough for measured FFT plans, whose last bits varied from process to process
    and made the Poisson draws diverge (SeReNet's score, which depends only on its input, moved in 1 of 3
    runs before the data projector planned by estimate)."""
    d, psf, model = setup
    scores = set()
    for i in range(4):
        out = tmp_path / f"r{i}.json"
        run("bench", "trained", "--model", model, "--psf", psf, "--size", 27, "--samples", "tubes",
            "--photons", "20", "--seed", 11, "--json", out)
        row = next(x for x in json.load(open(out))["results"] if x["method"] == "serenet")
        scores.add((row["ms_ssim"], row["psnr_db"], row["correlation"]))
    assert len(scores) == 1, scores


def test_bench_trained_depth_margin(setup, tmp_path):
    """--depth-margin reaches SeReNet (default 6 planes, recon/serenet.h): the report records it, the same data
    give the same RL rows and other SeReNet volumes with another margin, and a bad value is refused naming it."""
    import numpy as np
    import tifffile
    d, psf, model = setup
    reps, vols = {}, {}
    for m in (None, 0):
        tag = "default" if m is None else str(m)
        extra = [] if m is None else ["--depth-margin", m]
        run("bench", "trained", "--model", model, "--psf", psf, "--size", 9, "--samples", "bubbles", "--photons", "200",
            "--seed", 5, *extra, "--json", tmp_path / f"{tag}.json", "--save", tmp_path / tag)
        reps[tag] = json.load(open(tmp_path / f"{tag}.json"))
        vols[tag] = tifffile.imread(tmp_path / tag / "bubbles-200-serenet.tif")
    assert reps["default"]["depth_margin"] == 6 and reps["0"]["depth_margin"] == 0
    rl = {t: [(x["method"], x["ms_ssim"]) for x in r["results"] if x["method"].startswith("rl")] for t, r in reps.items()}
    assert rl["default"] == rl["0"]
    assert not np.array_equal(vols["default"], vols["0"])
    r = run("bench", "trained", "--model", model, "--psf", psf, "--depth-margin", -1, check=False)
    assert r.returncode == 2 and "--depth-margin -1: must be in [0, 1000] planes" in r.stderr
