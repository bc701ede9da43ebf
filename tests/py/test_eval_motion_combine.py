"""tools/eval_motion_combine.py: pooling two eval-motion runs gives numpy's means and paired statistics over
all their samples, the classic oracle is the r with the best pooled mean PSNR (not either run's own), and runs
that overlap in seeds or differ in motion are refused naming what is wrong."""
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.environ["SLFM_SOURCE_ROOT"]
TOOL = os.path.join(ROOT, "tools", "eval_motion_combine.py")
sys.path.insert(0, os.path.join(ROOT, "tools"))
import eval_motion_combine as emc  # noqa: E402

CONDITIONS = ("static", "rigid")
RS = (0.5, 1.0)
LABELS = ("TW-Net1", "TW-Net1+F")


def score(psnr, ssim):
    return {"psnr": float(np.mean(psnr)), "ms_ssim": float(np.mean(ssim)), "samples": len(psnr),
            "per_sample": {"psnr": list(map(float, psnr)), "ms_ssim": list(map(float, ssim))}}


def run_json(path, seed, n, rng, sweep_bias, rigid=6.0):
    """A run's JSON with random per-sample scores; returns (path, {(condition, column): (psnr, ssim)})."""
    truth, results = {}, []
    for c in CONDITIONS:
        cols = {"none": None, **{f"r{r}": None for r in RS}, **{lab: None for lab in LABELS}}
        for k in cols:
            bias = sweep_bias.get(k, 0.0)
            cols[k] = (35 + bias + rng.normal(0, 1, n), 0.98 + rng.normal(0, 0.001, n))
            truth[(c, k)] = cols[k]
        results.append({"condition": c, "none": {"truth": score(*cols["none"])},
                        "tw_sweep": [{"r": r, "truth": score(*cols[f"r{r}"])} for r in RS],
                        "twnet": [{"label": lab, "truth": score(*cols[lab])} for lab in LABELS]})
    d = {"preset": "63x-1.4", "photons": 1000.0, "rigid_px": rigid, "nonrigid_px": 5.0, "seed": seed,
         "samples": n, "volumes": {"lenslets": 51, "volume": [101, 663, 663], "view_size": 153, "results": results}}
    with open(path, "w") as f:
        json.dump(d, f)
    return path, truth


def test_pooled_statistics(tmp_path):
    rng = np.random.default_rng(5)
    # Run a prefers r = 0.5 on its own, run b (more samples) prefers r = 1.0, pooled r = 1.0 wins.
    a, ta = run_json(tmp_path / "a.json", 5000, 3, rng, {"r0.5": 2.0, "r1.0": 0.0})
    b, tb = run_json(tmp_path / "b.json", 5003, 6, rng, {"r0.5": -2.0, "r1.0": 1.0})
    runs, seeds = emc.load([str(a), str(b)])
    assert seeds == list(range(5000, 5009))
    tables = emc.combine(runs)
    for c in CONDITIONS:
        rbest, cols = tables[c]
        pooled = {k: (np.concatenate([ta[(c, k)][0], tb[(c, k)][0]]), np.concatenate([ta[(c, k)][1], tb[(c, k)][1]]))
                  for k in ["none", "r0.5", "r1.0", *LABELS]}
        want_r = max(RS, key=lambda r: pooled[f"r{r}"][0].mean())
        assert rbest == want_r
        assert np.allclose(cols["TW best r"][0], pooled[f"r{want_r}"][0])
        for lab in LABELS:
            for k in (0, 1):
                assert np.allclose(cols[lab][k], pooled[lab][k])
                m, se, above, n = emc.paired(cols[lab][k], cols["none"][k])
                d = pooled[lab][k] - pooled["none"][k]
                assert n == 9 and above == int((d > 0).sum())
                assert m == pytest.approx(d.mean(), abs=1e-12)
                assert se == pytest.approx(d.std(ddof=1) / math.sqrt(9), rel=1e-9)
    out = subprocess.run([sys.executable, TOOL, str(a), str(b)], capture_output=True, text=True, check=True).stdout
    print(out)
    assert "9 samples (seeds 5000..5008) from 2 run(s)" in out
    rigid_psnr = next(line for line in out.splitlines() if line.startswith("rigid"))
    assert f"{pooled['none'][0].mean():.3f}" in rigid_psnr


def test_refusals(tmp_path):
    rng = np.random.default_rng(6)
    a, _ = run_json(tmp_path / "a.json", 5000, 3, rng, {})
    b, _ = run_json(tmp_path / "b.json", 5002, 3, rng, {})
    r = subprocess.run([sys.executable, TOOL, str(a), str(b)], capture_output=True, text=True)
    assert r.returncode != 0 and "seeds [5002] already in an earlier run" in r.stderr
    c, _ = run_json(tmp_path / "c.json", 5010, 3, rng, {}, rigid=12.0)
    r = subprocess.run([sys.executable, TOOL, str(a), str(c)], capture_output=True, text=True)
    assert r.returncode != 0 and "rigid_px 12.0 differs" in r.stderr
    (tmp_path / "bad.json").write_text("{not json")
    r = subprocess.run([sys.executable, TOOL, str(tmp_path / "bad.json")], capture_output=True, text=True)
    assert r.returncode != 0 and "bad.json" in r.stderr
