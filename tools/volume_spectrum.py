#!/usr/bin/python3
"""Where a reconstruction's error sits, against the truth: lateral spatial frequency and depth.

For volumes [D][H][W] (TIFF stacks, e.g. the files `slfm bench trained --save DIR` writes), prints per
volume:
  - the lateral power ratio |FFT_xy(x)|^2 / |FFT_xy(truth)|^2 summed over all planes, per band of radial
    frequency (cycles per volume pixel). 1 means the band carries the truth's power; well below 1, the
    band is lost (a blurred volume); above 1, it carries more (noise or ringing).
  - the error's share per fifth of the depth range, and the Pearson correlation of the per-plane sums
    (the axial intensity profile) with the truth's.

    /usr/bin/python3 tools/volume_spectrum.py TRUTH.tif A.tif [B.tif ...] [--json OUT]
"""
import argparse
import json
import sys

import numpy as np
import tifffile

BANDS = [(0.0, 0.03), (0.03, 0.08), (0.08, 0.15), (0.15, 0.3), (0.3, 0.71)]


def band_power_ratios(x, truth, bands=BANDS):
    """Lateral power of x over that of the truth, per radial-frequency band (cycles / pixel)."""
    _, h, w = truth.shape
    fr = np.sqrt(np.fft.fftfreq(h)[:, None] ** 2 + np.fft.fftfreq(w)[None, :] ** 2)
    px = (np.abs(np.fft.fft2(x)) ** 2).sum(axis=0)
    pt = (np.abs(np.fft.fft2(truth)) ** 2).sum(axis=0)
    out = []
    for lo, hi in bands:
        m = (fr >= lo) & (fr < hi)
        out.append(float(px[m].sum() / pt[m].sum()) if pt[m].sum() > 0 else float("nan"))
    return out


def depth_report(x, truth, parts=5):
    e = (x - truth) ** 2
    tot = e.sum()
    d = truth.shape[0]
    shares = [float(e[i * d // parts:(i + 1) * d // parts].sum() / tot) if tot > 0 else 0.0 for i in range(parts)]
    zx, zt = x.sum(axis=(1, 2)), truth.sum(axis=(1, 2))
    corr = float(np.corrcoef(zx, zt)[0, 1]) if zx.std() > 0 and zt.std() > 0 else 0.0
    return shares, corr


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("truth")
    ap.add_argument("volumes", nargs="+")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    truth = tifffile.imread(a.truth).astype(np.float64)
    if truth.ndim != 3:
        sys.exit(f"volume_spectrum: {a.truth}: not a 3-D stack (shape {truth.shape})")
    rows = []
    print("bands (cycles/px): " + "  ".join(f"{lo:g}-{hi:g}" for lo, hi in BANDS))
    for path in a.volumes:
        x = tifffile.imread(path).astype(np.float64)
        if x.shape != truth.shape:
            sys.exit(f"volume_spectrum: {path}: shape {x.shape} is not the truth's {truth.shape}")
        ratios = band_power_ratios(x, truth)
        shares, corr = depth_report(x, truth)
        rows.append({"volume": path, "band_power_ratio": ratios, "error_share_by_depth_fifth": shares,
                     "axial_profile_correlation": corr})
        print(f"{path}: power ratio {' '.join(f'{r:.3f}' for r in ratios)}; error by depth fifth "
              f"{' '.join(f'{s:.2f}' for s in shares)}; axial profile r {corr:.3f}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"bands": BANDS, "volumes": rows}, f, indent=1)


if __name__ == "__main__":
    main(sys.argv[1:])
