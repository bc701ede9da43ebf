#!/usr/bin/python3
"""Where TW-Net's error is, and what its training target looks like, on the light fields
`slfm eval-motion --save DIR` writes (DIR/s<k>-<condition>-{measured,clean}.tif).

Per sample and condition, over every view of the file, PSNR (dB, offset removed, data range the clean
view's maximum, as eval-motion) against the noise-free static view of:
  none      the raw view X1
  X4        the central frame's ShiftCubic (what the issue's target substitutes)
  tgt       the issue's target: X1 with its 8-neighbour outliers (> 0.2 m, camera units) replaced by X4
  tgt+still the fixed target: the raw view on still views, the issue's rule otherwise
  TW.3/.5   the classic algorithm at r = 0.3 / 0.5
  oracle    TW with the best r per pixel (r in 0..1 by 0.05, chosen against the truth): the ceiling of any
            per-pixel r, so of TW-Net
  model     each model given (TW-Net through the torch reference, tests/py/twnet_torch.py)
plus the share of pixels the outlier rule marks, X1's and the target's PSNR on those pixels alone, and per
model its mean r on the outliers / elsewhere and the share of its squared error that falls on them.

  /usr/bin/python3 tools/twnet_diagnose.py DIR [MODEL.safetensors ...]
"""
import json
import os
import sys

import numpy as np
import tifffile
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "py"))
import twnet_torch as tt  # noqa: E402

KINDS = ["bubtub", "beads", "tubes", "bubbles"]
CONDITIONS = ["static", "rigid", "nonrigid"]


def psnr(ref, x, off, mask=None):
    ref, x = ref - off, x - off
    e = (ref - x) ** 2
    if mask is not None:
        if not mask.any():
            return float("nan")
        e = e[mask]
    return 10 * np.log10(ref.max() ** 2 / e.mean())


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    root, model_paths = sys.argv[1], sys.argv[2:]
    torch.set_num_threads(1)
    models = []
    for p in model_paths:
        m = tt.TWNet()
        m.load_arrays(tt.st_load(p)[0])
        models.append(m)
    head = f"{'sample':8s} {'cond':8s} {'outl%':>5s} | {'none':>6s} {'X4':>6s} {'tgt':>6s} {'tgt+still':>9s} " \
           f"{'TW.3':>6s} {'TW.5':>6s} {'oracle':>6s}" + "".join(f" {'model' + str(i + 1):>7s}" for i in range(len(models)))
    print(head + " | on outliers: X1, tgt | per model: r outl/else, error share on outliers")
    for s in range(len(KINDS)):
        for c in CONDITIONS:
            mp = os.path.join(root, f"s{s}-{c}-measured.tif")
            if not os.path.exists(mp):
                continue
            tif = tifffile.TiffFile(mp)
            meta = json.loads(tif.pages[0].description)
            off = float(meta["noise"]["offset_adu"])
            meas_all = tif.asarray().astype(np.float32).reshape(-1, *tif.pages[0].shape)
            clean_all = tifffile.imread(os.path.join(root, f"s{s}-{c}-clean.tif")).astype(np.float32)
            clean_all = clean_all.reshape(meas_all.shape)
            acc = {}

            def add(key, v):
                acc[key] = acc.get(key, 0) + v / len(meas_all)

            for meas, clean in zip(meas_all, clean_all):
                lo, hi = tt.view_range(meas)
                sc = tt.range_scale(lo, hi)
                x1 = torch.from_numpy(((meas.astype(np.float64) - lo) * sc).astype(np.float32))
                x = tt.shift_cubic(x1)
                tgt, nout = tt.outlier_target(x1, x[tt.CENTRE_TIME], 0.2, test=torch.from_numpy(meas))
                mask = (tgt != x1).numpy()

                def raw(a):
                    return np.asarray(a, np.float64) / sc + lo

                add("outl", 100 * nout / meas.size)
                add("none", psnr(clean, meas, off))
                add("X4", psnr(clean, raw(x[tt.CENTRE_TIME]), off))
                add("tgt", psnr(clean, raw(tgt), off))
                add("tgt+still", psnr(clean, meas if c == "static" else raw(tgt), off))
                add("TW.3", psnr(clean, raw(tt.tw_fuse(x1, x, 0.3)), off))
                add("TW.5", psnr(clean, raw(tt.tw_fuse(x1, x, 0.5)), off))
                best_e, best = None, None
                for r in np.linspace(0, 1, 21):
                    f = raw(tt.tw_fuse(x1, x, float(r)))
                    e = (f - clean) ** 2
                    if best_e is None:
                        best_e, best = e, f
                    else:
                        better = e < best_e
                        best_e, best = np.where(better, e, best_e), np.where(better, f, best)
                add("oracle", psnr(clean, best, off))
                add("x1@outl", psnr(clean, meas, off, mask))
                add("tgt@outl", psnr(clean, raw(tgt), off, mask))
                for i, m in enumerate(models):
                    with torch.no_grad():
                        r = m(torch.clamp(tt.split_phases(x1), min=0)[None])[0, 0]
                    f = raw(tt.tw_fuse(x1, x, r))
                    e = (f - clean) ** 2
                    rn = r.numpy()
                    add(f"m{i}", psnr(clean, f, off))
                    add(f"m{i}r_o", rn[mask].mean() if mask.any() else 1.0)
                    add(f"m{i}r_e", rn[~mask].mean())
                    add(f"m{i}share", e[mask].sum() / e.sum())
            line = f"{KINDS[s]:8s} {c:8s} {acc['outl']:5.2f} | {acc['none']:6.2f} {acc['X4']:6.2f} {acc['tgt']:6.2f} " \
                   f"{acc['tgt+still']:9.2f} {acc['TW.3']:6.2f} {acc['TW.5']:6.2f} {acc['oracle']:6.2f}"
            line += "".join(f" {acc[f'm{i}']:7.2f}" for i in range(len(models)))
            line += f" | {acc['x1@outl']:6.2f} {acc['tgt@outl']:6.2f} |"
            line += "".join(f" {acc[f'm{i}r_o']:.3f}/{acc[f'm{i}r_e']:.3f} {acc[f'm{i}share']:.2f}"
                            for i in range(len(models)))
            print(line)


if __name__ == "__main__":
    main()
