"""`slfm eval-motion --volume-model`: the volume-level comparison of motion correction (issue 6 §3) on the
`test` preset, with a random SeReNet (PyTorch's initialisation, converted: its quality numbers mean nothing,
the test checks the wiring) and the shipped TW-Net. What must hold whatever the weights:
- the classic algorithm at r = 1 is the raw view, so its volume scores equal no correction's exactly;
- the still, noise-free reconstruction is the same volume in every condition (same sample), so its scores
  are equal;
- against the still reconstruction, motion costs PSNR (rigid and non-rigid below static, uncorrected);
- the reported best r is the sweep's argmax; every number is finite;
- bad options and a missing model fail with a message naming them."""
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
import serenet_torch_ref as ref  # noqa: E402

SLFM = os.environ["SLFM_BIN"]
TWNET = os.path.join(os.environ["SLFM_SOURCE_ROOT"], "models", "twnet-63x-1.4.safetensors")


def run(tmp, *args):
    env = dict(os.environ, SLFM_CACHE_DIR=str(tmp / "cache"), OMP_NUM_THREADS="2")
    return subprocess.run([SLFM, "eval-motion", "--preset", "test", *map(str, args)], capture_output=True,
                          text=True, timeout=600, env=env)


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    d = tmp_path_factory.mktemp("evm")
    model = ref.random_model_file(d, 3)
    # Without SeReNet's depth margin: this random network's output on the 9-plane test volumes is then all
    # zero on one sample only (with the default margin of 6, on both), which test_all_zero_... needs.
    r = run(d, "--lenslets", 8, "--samples", 2, "--model", TWNET, "--adaptive", "--volume-model", model,
            "--volume-lenslets", 6, "--depth-margin", 0, "--json", d / "ev.json")
    assert r.returncode == 0, r.stderr
    return d, r.stdout, json.loads((d / "ev.json").read_text()), r.stderr


def test_structure(evaluated):
    d, out, j, _ = evaluated
    assert "Volumes: SeReNet" in out and "against the truth" in out and "still, noise-free" in out
    v = j["volumes"]
    assert v["views"] == 49 and v["view_size"] == 18 and v["lenslets"] == 6 and v["depth_margin"] == 0
    assert "(depth margin 0)" in out
    assert v["volume"][1:] == [78, 78]
    conds = [row["condition"] for row in v["results"]]
    assert conds == ["static", "rigid", "non-rigid"]
    for row in v["results"]:
        assert len(row["tw_sweep"]) == 11 and [e["label"] for e in row["twnet"]] == ["TW-Net1", "adaptive"]
        scores = [row["still_clean"]["truth"], row["none"]["truth"], row["none"]["still"]]
        scores += [e[k] for e in row["tw_sweep"] + row["twnet"] for k in ("truth", "still")]
        for s in scores:
            for k in ("psnr", "ms_ssim", "corr"):
                assert math.isfinite(s[k]), (row["condition"], s)


def test_adaptive_column(evaluated):
    """--adaptive adds adaptive TW (recon/motion_adaptive.h) beside the TW-Net model at both levels, and its r
    is lower on moving samples than on static ones. (Its quality is not asserted here: its kappa was tuned
    on 63x-1.4 views of 153x153; on this preset's 24x24 views it keeps mean r 0.95 on the static samples but
    costs them 1.7 dB.)"""
    _, out, j, _ = evaluated
    assert "adaptive: TW with r per pixel" in out
    rows = {row["condition"]: row for row in j["results"]}
    for row in j["results"]:
        assert [e["label"] for e in row["twnet"]] == ["TW-Net1", "adaptive"]
        assert all(math.isfinite(e["psnr"]) and 0 <= e["mean_r"] <= 1 for e in row["twnet"])
    st = rows["static"]
    assert st["twnet"][1]["mean_r"] > 0.9, st["twnet"][1]
    # Moving samples: it lowers r where the exposures disagree.
    assert rows["rigid"]["twnet"][1]["mean_r"] < st["twnet"][1]["mean_r"]


def test_per_sample_and_paired(evaluated):
    """Every volume score lists its samples (their mean is the score), and the paired differences against no
    correction and the classic oracle are those of the per-sample values (numpy: mean, standard error with
    n - 1, samples above), printed in their own tables."""
    _, out, j, _ = evaluated
    assert "paired against the truth: each column minus no correction" in out
    assert "minus the classic TW at its best r" in out

    def values(score, metric):
        return np.array([np.nan if v is None else v for v in score["per_sample"][metric]], float)

    for row in j["volumes"]["results"]:
        none = row["none"]["truth"]
        oracle = row["tw_sweep"][round(row["best_r_truth"] * 10)]["truth"]
        for metric in ("psnr", "ms_ssim"):
            for score in [none, row["still_clean"]["truth"], row["none"]["still"], oracle]:
                v = values(score, metric)
                assert len(v) == 2
                if score["samples"]:
                    assert np.nanmean(v) == pytest.approx(score[metric], rel=1e-12, abs=1e-12)
            pairs = [(row["best_r_truth_paired_none"][metric], oracle, none)]
            for e in row["twnet"]:
                pairs += [(e["truth_paired"]["none"][metric], e["truth"], none),
                          (e["truth_paired"]["tw_best"][metric], e["truth"], oracle)]
            for got, a, b in pairs:
                d = values(a, metric) - values(b, metric)
                d = d[np.isfinite(d)]
                assert got["samples"] == len(d) == 2 and got["above"] == int((d > 0).sum())
                assert got["mean"] == pytest.approx(d.mean(), abs=1e-12)
                assert got["standard_error"] == pytest.approx(d.std(ddof=1) / np.sqrt(len(d)), abs=1e-12)


def test_r1_is_no_correction(evaluated):
    for row in evaluated[2]["volumes"]["results"]:
        r1 = row["tw_sweep"][10]
        assert r1["r"] == 1.0
        assert r1["truth"] == row["none"]["truth"] and r1["still"] == row["none"]["still"], row["condition"]


def test_still_reconstruction_same_in_every_condition(evaluated):
    rows = evaluated[2]["volumes"]["results"]
    assert rows[0]["still_clean"]["truth"] == rows[1]["still_clean"]["truth"] == rows[2]["still_clean"]["truth"]


def test_motion_costs_volume_quality(evaluated):
    rows = {row["condition"]: row for row in evaluated[2]["volumes"]["results"]}
    static = rows["static"]["none"]["still"]["psnr"]
    assert rows["rigid"]["none"]["still"]["psnr"] < static - 3
    assert rows["non-rigid"]["none"]["still"]["psnr"] < static - 1


def test_best_r_is_the_sweep_argmax(evaluated):
    for row in evaluated[2]["volumes"]["results"]:
        for ref_name, key in (("truth", "best_r_truth"), ("still", "best_r_still")):
            psnr = [e[ref_name]["psnr"] for e in row["tw_sweep"]]
            assert row[key] == pytest.approx(psnr.index(max(psnr)) / 10), (row["condition"], ref_name)


def test_all_zero_still_reconstruction_is_left_out(evaluated):
    """This random network's output is all zero on the bead sample (its ReLU output clamps): that volume has no
    peak, so it cannot be a reference; the sample is left out of that comparison, and said so."""
    _, out, j, err = evaluated
    assert "sample 2: SeReNet's still reconstruction is all zero" in err
    assert "1 of 2 samples" in out
    for row in j["volumes"]["results"]:
        assert row["none"]["still"]["samples"] == 1 and row["none"]["truth"]["samples"] == 2


def test_without_volume_model_says_not_measured(tmp_path):
    r = run(tmp_path, "--lenslets", 4, "--samples", 1, "--views", "centre")
    assert r.returncode == 0, r.stderr
    assert "volume-level: not measured" in r.stdout


def test_adaptive_settings(tmp_path):
    """--adaptive-kappa K[c][/B],...: one adaptive column per setting, labelled; a larger kappa and
    compensation with a heavier blur weight raise r on moving samples; malformed lists are refused."""
    r = run(tmp_path, "--lenslets", 8, "--samples", 1, "--adaptive-kappa", "2.5,2.5c/4,40", "--json", tmp_path / "a.json")
    assert r.returncode == 0, r.stderr
    assert "kappa 2.5,2.5c/4,40" in r.stdout
    rows = {row["condition"]: row for row in json.loads((tmp_path / "a.json").read_text())["results"]}
    for row in rows.values():
        assert [e["label"] for e in row["twnet"]] == ["k=2.5/1", "k=2.5c/4", "k=40/1"]
    mr = [e["mean_r"] for e in rows["rigid"]["twnet"]]
    assert mr[0] < mr[1] and mr[0] < mr[2], mr
    for bad in ["2.5x", "1,2,3,4,5", "1c/", ""]:
        r = run(tmp_path, "--lenslets", 4, "--samples", 1, "--adaptive-kappa", bad)
        assert r.returncode == 2 and "--adaptive-kappa" in r.stderr, (bad, r.stderr)
    r = run(tmp_path, "--lenslets", 4, "--samples", 1, "--adaptive-kappa", "1c/-1")
    assert r.returncode == 1 and "blur weight -1" in r.stderr, r.stderr


def test_flow_columns(tmp_path):
    """--flow and --twnet-flow: a flow column and one per model fusing the flow-compensated view, labelled and
    described; flow never fuses (mean r 1), and the model reading the flow-compensated view sees less motion
    than on the raw view (a higher mean r where the sample drifts); flow corrects a drifting view better than
    no correction."""
    r = run(tmp_path, "--lenslets", 8, "--samples", 1, "--model", TWNET, "--twnet-flow", "--flow", "--json",
            tmp_path / "f.json")
    assert r.returncode == 0, r.stderr
    assert "TW-Net<k>+F" in r.stdout and "flow: flow compensation alone" in r.stdout
    rows = {row["condition"]: row for row in json.loads((tmp_path / "f.json").read_text())["results"]}
    for row in rows.values():
        labels = [e["label"] for e in row["twnet"]]
        assert labels == ["TW-Net1", "TW-Net1+F", "flow"], labels
        net, net_flow, flow = row["twnet"]
        assert flow["mean_r"] == 1, flow
    # Measured: static 0.857 both (no velocity survives the gate, S is the view), rigid 0.650 -> 0.913,
    # non-rigid 0.839 -> 0.875.
    net, net_flow = rows["static"]["twnet"][:2]
    assert net_flow["mean_r"] == pytest.approx(net["mean_r"], abs=0.01), (net, net_flow)
    net, net_flow = rows["rigid"]["twnet"][:2]
    assert net_flow["mean_r"] > net["mean_r"] + 0.1, (net, net_flow)
    assert rows["rigid"]["twnet"][2]["psnr"] > rows["rigid"]["psnr_none"] + 1, rows["rigid"]
    doc = json.loads((tmp_path / "f.json").read_text())
    assert doc["flow"] == {"window": 61, "gate": 400, "lambda": pytest.approx(0.1), "iterations": 2}, doc["flow"]
    assert "flow parameters: window 61, gate 400, lambda 0.1, 2 iterations" in r.stdout


def test_flow_settings(tmp_path):
    """The --flow-* options reach both flow columns, are recorded, and change what is measured; a bad value is
    refused naming it."""
    def flow_psnr(*extra):
        out = tmp_path / "s.json"
        r = run(tmp_path, "--lenslets", 8, "--samples", 1, "--views", "centre", "--flow", "--json", out, *extra)
        assert r.returncode == 0, r.stderr
        doc = json.loads(out.read_text())
        return doc["flow"], {row["condition"]: row["twnet"][0]["psnr"] for row in doc["results"]}, r.stdout

    _, default, _ = flow_psnr()
    params, first_order, stdout = flow_psnr("--flow-window", 9, "--flow-iterations", 0, "--flow-gate", 50)
    assert params == {"window": 9, "gate": 50, "lambda": pytest.approx(0.1), "iterations": 0}, params
    assert "window 9, gate 50, lambda 0.1, 0 iterations" in stdout
    assert first_order["rigid"] != default["rigid"], (first_order, default)
    r = run(tmp_path, "--lenslets", 8, "--samples", 1, "--flow", "--flow-window", 4)
    assert r.returncode != 0 and "window 4" in r.stderr, r.stderr
    r = run(tmp_path, "--lenslets", 8, "--samples", 1, "--flow", "--flow-lambda", -1)
    assert r.returncode != 0 and "lambda -1" in r.stderr, r.stderr


def test_bad_input(tmp_path):
    r = run(tmp_path, "--volume-lenslets", 3, "--volume-model", "x.safetensors")
    assert r.returncode == 2 and "--volume-lenslets" in r.stderr
    r = run(tmp_path, "--depth-margin", -1, "--volume-model", "x.safetensors")
    assert r.returncode == 2 and "--depth-margin -1" in r.stderr
    missing = tmp_path / "missing.safetensors"
    r = run(tmp_path, "--lenslets", 4, "--samples", 1, "--views", "centre", "--volume-model", missing)
    assert r.returncode != 0 and "missing.safetensors" in r.stderr, r.stderr
