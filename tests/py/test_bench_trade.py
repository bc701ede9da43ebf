"""`slfm bench trade` at a tiny size on the `test` preset: the JSON, Markdown and SVG outputs have the
structure issue 9 asks for and sane values (never timings as pass/fail: only that they are positive and
finite). SeReNet and F-SeReNet run with random weights (PyTorch's initialisation, converted, plus a random
F-SeReNet head), so their quality numbers mean nothing here: the test checks the structure and that each
ran. TW-Net is the shipped 63x model (a 2-D network over a view's phases: it runs on any view size) on
the moving data set. Also `slfm recon`'s skipping flags: the metadata records what was modelled, and
--full-depth / --no-skip-tiles turn it off."""
import json
import math
import os
import struct
import subprocess
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import tifffile

import serenet_torch_ref as ref

SLFM = os.environ["SLFM_BIN"]
TWNET = os.path.join(os.environ["SLFM_SOURCE_ROOT"], "models", "twnet-63x-1.4.safetensors")
STATIC = ["rl-1", "rl-3", "rl-10", "rl-30", "rl-10+dao", "predao+rl-10", "rl-10+skip", "serenet", "predao+serenet",
          "fserenet"]
MOVING = ["moving+rl-10", "twnet+rl-10", "moving+serenet", "twnet+serenet"]


def fserenet_from(base, path, seed):
    """An F-SeReNet file: the base SeReNet's tensors and a random head (recon/fserenet.h's shapes)."""
    raw = open(base, "rb").read()
    n = struct.unpack("<Q", raw[:8])[0]
    head = json.loads(raw[8:8 + n])
    meta = head.pop("__metadata__")
    data = raw[8 + n:]
    tensors = {k: np.frombuffer(data[v["data_offsets"][0]:v["data_offsets"][1]], "<f4").reshape(v["shape"])
               for k, v in head.items()}
    rng = np.random.default_rng(seed)
    for i, (ci, co) in enumerate([(8, 8), (8, 16), (16, 16), (32, 8), (16, 8), (8, 1)]):
        b = 1 / math.sqrt(ci * 27)
        tensors[f"axial.{i}.weight"] = rng.uniform(-b, b, (co, ci, 3, 3, 3)).astype(np.float32)
        tensors[f"axial.{i}.bias"] = rng.uniform(0, b, co).astype(np.float32)
    hdr, off, blobs = {}, 0, []
    for k, a in tensors.items():
        blob = np.ascontiguousarray(a, "<f4").tobytes()
        hdr[k] = {"dtype": "F32", "shape": list(a.shape), "data_offsets": [off, off + len(blob)]}
        off += len(blob)
        blobs.append(blob)
    hdr["__metadata__"] = {**meta, "format": "slfm-fserenet", "base": os.path.basename(base)}
    h = json.dumps(hdr).encode()
    open(path, "wb").write(struct.pack("<Q", len(h)) + h + b"".join(blobs))


def run(*args):
    return subprocess.run([SLFM, *map(str, args)], capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def trade(tmp_path_factory):
    d = tmp_path_factory.mktemp("trade")
    ref.random_model_file(d, 5)
    fserenet_from(d / "random.safetensors", d / "f.safetensors", 7)
    r = run("bench", "trade", "--preset", "test", "--samples", "beads,tubes", "--photons", "2000", "--size", 12,
            "--rl-iters", "1,3,10,30", "--model", d / "random.safetensors", "--allow-untrained", "--fmodel",
            d / "f.safetensors", "--twnet", TWNET, "--motion-px", 3, "--psf-cache", d / "cache", "-q", "-o", d / "out")
    assert r.returncode == 0, r.stderr
    return d


def test_json_structure(trade):
    t = json.loads((trade / "out" / "trade.json").read_text())
    assert t["format"] == "slfm-trade" and t["version"] == 1 and t["preset"] == "test"
    assert t["model_trained"] is False
    names = [m["mode"] for m in t["modes"]]
    for want in STATIC + MOVING:
        assert want in names, names
    patches = [n for n in names if n.startswith("serenet-p") and not n.endswith("+skip")]
    assert sorted(patches) == ["serenet-p3-o1", "serenet-p6-o1", "serenet-p6-o2"], patches  # sizes 6 and 3
    assert sum(n.startswith("serenet-p") and n.endswith("+skip") for n in names) == 1
    assert len(set(names)) == len(names)
    moving = {m["mode"] for m in t["modes"] if m["moving"]}
    assert moving == set(MOVING)
    # 2 samples x 1 photon level, each static and moving: every mode ran on every data set of its kind.
    assert len(t["runs"]) == 2 * len(names)
    assert {r["mode"] for r in t["runs"] if r["moving"]} == moving
    for m in t["modes"]:
        assert m["runs"] == 2
        assert m["seconds"] > 0 and math.isfinite(m["seconds"])
        assert m["peak_mb"] > 1
        assert -1 <= m["ms_ssim"] <= 1 and math.isfinite(m["psnr_db"])
        assert 0 <= m["work_fraction"] <= 1
        assert isinstance(m["pareto"], bool)
    runs = {(r["mode"], r["sample"], r["photons"]): r for r in t["runs"]}
    # serenet-bf16: measured where the CPU has AVX-512 BF16, else listed as unavailable with the reason;
    # it scores like serenet (the same weights, bfloat16 convolutions).
    flags = open("/proc/cpuinfo").read()
    if " avx512_bf16" in flags and " avx512bw" in flags:
        for s in ("beads", "tubes"):
            b, f = runs[("serenet-bf16", s, 2000)], runs[("serenet", s, 2000)]
            assert abs(b["ms_ssim"] - f["ms_ssim"]) < 0.01, (b, f)
    else:
        assert "serenet-bf16" not in names
        assert any(u["mode"] == "serenet-bf16" and "AVX-512 BF16" in u["reason"] for u in t["unavailable"])
    # Resolution is measured on the bead sample only (blobs in tubes are not point sources).
    assert all(r["beads"] == 0 and r["fwhm_xy_um"] == 0 and r["info_per_s"] == 0 for r in t["runs"] if r["sample"] == "tubes")
    # F-SeReNet ran (a random head: a non-zero, finite volume, scored like the others).
    for s in ("beads", "tubes"):
        assert not runs[("fserenet", s, 2000)]["all_zero"]
    # RL's quality against the truth: more iterations are not worse than one at 2000 photons (RL 1 is a
    # blurred back projection).
    assert runs[("rl-10", "beads", 2000)]["psnr_db"] >= runs[("rl-1", "beads", 2000)]["psnr_db"] - 0.5
    # Skipping RL modelled no more than all depths and gives the full run's quality within 0.01.
    for s in ("beads", "tubes"):
        for p in (2000,):
            full, skip = runs[("rl-10", s, p)], runs[("rl-10+skip", s, p)]
            assert skip["work_fraction"] <= 1
            assert abs(skip["ms_ssim"] - full["ms_ssim"]) <= 0.01
            # Where RL's time went: setup and iterations add up to the run's time (figures, not pass/fail).
            for r in (full, skip):
                assert r["setup_seconds"] > 0 and r["iteration_seconds"] > 0
                assert abs(r["setup_seconds"] + r["iteration_seconds"] - r["seconds"]) <= 1e-5 * r["seconds"] + 1e-6  # JSON keeps ~7 digits
            assert isinstance(skip["setup_shared"], bool) and skip["estimate_seconds"] > 0
    q = t["rl_skip_time"]
    assert q["mode"] == "rl-10+skip" and q["baseline"] == "rl-10" and q["continuation"] == "auto"
    assert q["data_sets"] == 2 and 0 < q["work_fraction_mean"] <= 1 and q["time_fraction_of_sums"] > 0
    assert 0 <= q["shared_runs"] <= 2 and 0 < q["skip_setup_seconds"] < q["skip_seconds"]
    # Motion during the scan costs RL quality against the same truth (tubes: structure everywhere), and
    # TW-Net changes RL's input (its result differs from the uncorrected one).
    assert runs[("moving+rl-10", "tubes", 2000)]["psnr_db"] < runs[("rl-10", "tubes", 2000)]["psnr_db"]
    for s in ("beads", "tubes"):
        assert runs[("twnet+rl-10", s, 2000)]["psnr_db"] != runs[("moving+rl-10", s, 2000)]["psnr_db"]
    # The Pareto fronts, one per data set: the fastest mode of each is on its front; every mode off it is
    # dominated by one on the same front.
    for mv in (False, True):
        rows = [m for m in t["modes"] if m["moving"] == mv]
        front = [m for m in rows if m["pareto"]]
        assert min(rows, key=lambda m: m["seconds"]) in front
        for m in rows:
            if not m["pareto"]:
                assert any(f["seconds"] <= m["seconds"] and f["ms_ssim"] >= m["ms_ssim"] for f in front)
    assert [u for u in t["unavailable"] if u["mode"] != "serenet-bf16"] == []  # bf16: this CPU's, checked above
    assert t["motion"]["rigid_px"] == 3 and t["motion"]["twnet_model"] == TWNET
    assert t["fmodel_trained"] is False and t["model_trained"] is False
    assert t["bench_seconds"] > 0 and len(t["load_average"]["start"]) == 3 and len(t["load_average"]["end"]) == 3


def test_unavailable_reasons(tmp_path, trade):
    """Without --model, --fmodel and --twnet those modes are listed with the reason (F-SeReNet: no trained
    model ships), not measured."""
    r = run("bench", "trade", "--preset", "test", "--samples", "beads", "--photons", "2000", "--size", 9,
            "--rl-iters", "1", "--only", "rl", "--psf-cache", trade / "cache", "-q", "-o", tmp_path / "o")
    assert r.returncode == 0, r.stderr
    t = json.loads((tmp_path / "o" / "trade.json").read_text())
    assert [m["mode"] for m in t["modes"]] == ["rl-1"] and t["modes"][0]["moving"] is False
    un = {u["mode"]: u["reason"] for u in t["unavailable"]}
    assert set(un) == {"serenet", "fserenet", "twnet"}
    assert "no --fmodel" in un["fserenet"] and "no trained F-SeReNet model ships" in un["fserenet"]
    assert "moving samples not measured" in un["twnet"]
    assert "motion" not in t and "Moving samples" not in (tmp_path / "o" / "trade.md").read_text()


def test_markdown_and_svg(trade):
    t = json.loads((trade / "out" / "trade.json").read_text())
    md = (trade / "out" / "trade.md").read_text()
    summary = md.split("MS-SSIM per data set")[0]  # the static and the moving summary tables
    rows = [l for l in summary.splitlines() if l.startswith("| ") and not l.startswith("| mode") and "---" not in l]
    assert len(rows) == len(t["modes"])
    # The per-data-set table: a row per mode and the background row, a column per data set.
    per = md.split("MS-SSIM per data set")[1].split("\n\n")[1].splitlines()
    assert per[0] == "| mode | beads 2000 | tubes 2000 |" and len(per) == 2 + len(t["modes"]) + 1
    assert per[-1].startswith("| (all background) |")
    assert "fserenet" in md and "Preset test" in md and "Moving samples (peak drift 3" in md
    svg = ET.parse(trade / "out" / "trade.svg").getroot()
    ns = {"s": "http://www.w3.org/2000/svg"}
    lines = svg.findall("s:polyline", ns)
    families = {m["family"] for m in t["modes"]}
    assert len(lines) == len(families) + 2  # a curve per family and the two Pareto fronts
    for fid, mv in (("pareto-front", False), ("pareto-front-moving", True)):
        front = [l for l in lines if l.get("id") == fid][0]
        assert len(front.get("points").split()) == sum(m["pareto"] for m in t["modes"] if m["moving"] == mv)
    assert len([c for c in svg.findall("s:circle", ns) if c.get("class") == "pareto"]) == sum(
        m["pareto"] for m in t["modes"])


def test_bad_arguments(tmp_path):
    r = run("bench", "trade", "--preset", "nope", "-o", tmp_path / "o")
    assert r.returncode == 1 and "nope" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = run("bench", "trade", "--preset", "test", "--photons", "20,x", "-o", tmp_path / "o")
    assert r.returncode == 1 and "--photons" in r.stderr
    r = run("bench", "trade", "--preset", "test")
    assert r.returncode == 2
    r = run("bench", "trade", "--preset", "test", "--rl-iters", "3,1", "-o", tmp_path / "o")
    assert r.returncode == 2 and "--rl-iters" in r.stderr
    r = run("bench", "trade", "--preset", "test", "--twnet", TWNET, "--motion-px", 0, "-o", tmp_path / "o")
    assert r.returncode == 2 and "--motion-px" in r.stderr
    r = run("bench", "trade", "--preset", "test", "--twnet", tmp_path / "none.safetensors", "-o", tmp_path / "o")
    assert r.returncode == 1 and "none.safetensors" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = run("bench", "trade", "--preset", "test", "--fmodel", tmp_path / "nof.safetensors", "-o", tmp_path / "o")
    assert r.returncode == 1 and "nof.safetensors" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def meta_of(path):
    """The method's metadata: the slfm/reconstruction MapAnnotation of an OME-TIFF, else the JSON description."""
    with tifffile.TiffFile(path) as tf:
        if not tf.is_ome:
            return json.loads(tf.pages[0].description)
        o = tifffile.xml2dict(tf.ome_metadata)["OME"]
    m = o["StructuredAnnotations"]["MapAnnotation"]["Value"]["M"]
    ann = {e["K"]: e["value"] for e in (m if isinstance(m, list) else [m])}
    return json.loads(ann["json"])


def test_skip_setup_fresh_same_result(trade, tmp_path):
    """rl+skip with a second setup after the pilot (--skip-setup fresh, the code before session 5) scores as
    with the pilot's setup shared (the default): the volumes agree bitwise where the FFT grids agree and to
    RL's float sensitivity elsewhere (tests/test_rl_narrow.c); here MS-SSIM within 1e-3."""
    t = json.loads((trade / "out" / "trade.json").read_text())
    r = run("bench", "trade", "--preset", "test", "--samples", "beads,tubes", "--photons", "2000", "--size", 12,
            "--rl-iters", "10", "--only", "rl,rl+skip", "--skip-setup", "fresh", "--psf-cache", trade / "cache", "-q",
            "-o", tmp_path / "fresh")
    assert r.returncode == 0, r.stderr
    f = json.loads((tmp_path / "fresh" / "trade.json").read_text())
    assert f["rl_skip_time"]["continuation"] == "fresh" and f["rl_skip_time"]["shared_runs"] == 0
    shared = {r["sample"]: r for r in t["runs"] if r["mode"] == "rl-10+skip"}
    fresh = {r["sample"]: r for r in f["runs"] if r["mode"] == "rl-10+skip"}
    for s in ("beads", "tubes"):
        assert fresh[s]["setup_shared"] is False
        assert abs(fresh[s]["ms_ssim"] - shared[s]["ms_ssim"]) <= 1e-3, (s, fresh[s]["ms_ssim"], shared[s]["ms_ssim"])
        assert fresh[s]["work_fraction"] == shared[s]["work_fraction"]
    r = run("bench", "trade", "--preset", "test", "--samples", "beads", "--photons", "2000", "--size", 12,
            "--only", "rl", "--skip-setup", "twice", "-q", "-o", tmp_path / "bad")
    assert r.returncode == 2 and "--skip-setup 'twice'" in r.stderr


def test_recon_skips_recorded(trade, tmp_path):
    """A bead sample on the test preset: slfm recon records the modelled depths and tiles; the flags turn
    the skipping off (every plane and patch modelled)."""
    d = tmp_path
    r = run("sim", "--preset", "test", "--sample", "beads", "--seed", 3, "--size", 12, "--psf-cache", trade / "cache",
            "-o", d / "sim")
    assert r.returncode == 0, r.stderr
    r = run("psf", "--preset", "test", "-o", d / "psf.tif", "-q")
    assert r.returncode == 0, r.stderr
    model = trade / "random.safetensors"
    base = ["recon", "--method", "serenet", "--model", model, "--allow-untrained", "--psf", d / "psf.tif", "-q",
            "--patch", 6, "--overlap", 2, d / "sim" / "views.tif"]
    assert run(*base, "-o", d / "a.tif").returncode == 0
    assert run(*base, "--full-depth", "--no-skip-tiles", "-o", d / "b.tif").returncode == 0
    a, b = meta_of(d / "a.tif")["skipped"], meta_of(d / "b.tif")["skipped"]
    assert a["depths"]["enabled"] is True and b["depths"]["enabled"] is False and b["tiles"]["enabled"] is False
    assert b["tiles"]["skipped"] == 0 and b["macs_done"] == b["macs_full"] and b["depths"]["modelled_planes"] == 9
    assert 0 <= a["macs_done"] <= a["macs_full"] == b["macs_full"]
    assert a["tiles"]["patches"] == b["tiles"]["patches"] and a["tiles"]["level"] > 0
    # RL: the skip block and the convergence stop are recorded.
    r = run("recon", "--method", "rl", "--iters", 3, "--psf", d / "psf.tif", d / "sim" / "views.tif", "-o",
            d / "rl.ome.tif", "-q", "--report", d / "rep.json")
    assert r.returncode == 0, r.stderr
    rep = json.loads((d / "rep.json").read_text())
    sk = rep["skipped"]
    assert sk["depths"]["enabled"] is True and sk["iterations_max"] == 3 and sk["tolerance"] == 1e-3
    # The occupied depths come from the votes and the pilot RL (recon/rl_extent.h); both are recorded.
    dep = sk["depths"]
    assert dep["pilot_iterations"] == 1 and dep["pilot_seconds"] > 0 and dep["votes_um"] is not None
    assert isinstance(dep["setup_shared"], bool)  # RL over the modelled depths reused the pilot's setup, or not
    assert dep["pilot_um"] is None or dep["modelled_um"][0] <= dep["pilot_um"][0] <= dep["pilot_um"][1] <= dep["modelled_um"][1]
    assert dep["modelled_um"][0] <= dep["votes_um"][0] <= dep["votes_um"][1] <= dep["modelled_um"][1]
    assert len(rep["z_um"]) == 9
    r = run("recon", "--method", "rl", "--iters", 3, "--full-depth", "--tolerance", 0, "--psf", d / "psf.tif",
            d / "sim" / "views.tif", "-o", d / "rl2.ome.tif", "-q", "--report", d / "rep2.json")
    assert r.returncode == 0, r.stderr
    sk2 = json.loads((d / "rep2.json").read_text())["skipped"]
    assert sk2["depths"]["enabled"] is False and sk2["iterations_done"] == 3 and sk2["converged"] is False
