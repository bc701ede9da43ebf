#!/usr/bin/python3
"""Sweep adaptive TW's parameters (recon/motion_adaptive.h) on saved light fields.

On the light fields `slfm eval-motion --save DIR` writes (DIR/s<k>-<condition>-{measured,clean}.tif), runs
`slfm motion --method adaptive` with each WINDOW:KAPPA:SMOOTH given and prints, per condition, the PSNR (dB,
offset removed, data range the clean view's maximum, as eval-motion) of the corrected views against the
still, noise-free ones: the mean over the views of a sample, then over the samples.

  /usr/bin/python3 tools/adaptive_sweep.py DIR [--slfm build/daemon/slfm] 91:2.5:1 61:4:1 ...

The defaults were chosen this way on a tuning set of seeds 7000.. (docs/motion.md, "Adaptive TW"); the
held-out seeds 5000.. are for evaluation only.
"""
import argparse
import json
import os
import subprocess
import tempfile

import numpy as np
import tifffile

CONDITIONS = ["static", "rigid", "nonrigid"]


def psnr(ref, x, off):
    ref, x = ref - off, x - off
    return 10 * np.log10(ref.max() ** 2 / ((ref - x) ** 2).mean())


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dir")
    ap.add_argument("combos", nargs="+", help="WINDOW:KAPPA:SMOOTH")
    ap.add_argument("--slfm", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "build", "daemon",
                                                   "slfm"))
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out_path = os.path.join(tmp, "o.tif")
        for combo in a.combos:
            w, k, sm = combo.split(":")
            means = []
            for c in CONDITIONS:
                per_sample = []
                s = 0
                while os.path.exists(os.path.join(a.dir, f"s{s}-{c}-measured.tif")):
                    mp = os.path.join(a.dir, f"s{s}-{c}-measured.tif")
                    off = float(json.loads(tifffile.TiffFile(mp).pages[0].description)["noise"]["offset_adu"])
                    subprocess.run([a.slfm, "motion", "-q", "--method", "adaptive", "--adaptive-window", w,
                                    "--adaptive-kappa", k, "--adaptive-smooth", sm, mp, "-o", out_path], check=True)
                    o = tifffile.imread(out_path).reshape(-1, *tifffile.TiffFile(mp).pages[0].shape)
                    clean = tifffile.imread(os.path.join(a.dir, f"s{s}-{c}-clean.tif")).astype(np.float32)
                    clean = clean.reshape(o.shape)
                    per_sample.append(np.mean([psnr(clean[v], o[v], off) for v in range(len(o))]))
                    s += 1
                means.append(np.mean(per_sample) if per_sample else float("nan"))
            print(f"w {w:>3} k {k:>3} smooth {sm:>2}: static {means[0]:.2f} rigid {means[1]:.2f} nonrigid {means[2]:.2f}",
                  flush=True)


if __name__ == "__main__":
    main()
