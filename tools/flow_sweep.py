#!/usr/bin/python3
"""PSNR of `slfm motion --method flow` on the light fields `slfm eval-motion --save DIR` writes
(DIR/s<k>-<condition>-{measured,clean}.tif), per condition, against the noise-free static views (offset removed,
data range the clean view's maximum, as eval-motion), for each setting given: how the flow parameters were chosen
(docs/motion.md, "Flow compensation").

  /usr/bin/python3 tools/flow_sweep.py SLFM DIR "" "--flow-window 45" "--flow-iterations 8" ...

Each setting is one string of extra `slfm motion` options ("" for the defaults)."""
import json
import os
import shlex
import subprocess
import sys
import tempfile

import numpy as np
import tifffile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from twnet_diagnose import CONDITIONS, psnr  # noqa: E402


def main():
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    slfm, root, settings = sys.argv[1], sys.argv[2], sys.argv[3:]
    with tempfile.TemporaryDirectory() as tmp:
        out_path = os.path.join(tmp, "flow.tif")
        print(f"{'setting':40s} " + " ".join(f"{c:>9s}" for c in CONDITIONS))
        for setting in settings:
            rows = {}
            for s in range(100):
                for c in CONDITIONS:
                    mp = os.path.join(root, f"s{s}-{c}-measured.tif")
                    if not os.path.exists(mp):
                        continue
                    subprocess.run([slfm, "motion", "--method", "flow", "-q", *shlex.split(setting), mp, "-o",
                                    out_path], check=True)
                    off = float(json.loads(tifffile.TiffFile(mp).pages[0].description)["noise"]["offset_adu"])
                    out = tifffile.imread(out_path).astype(np.float64).reshape(-1, *tifffile.TiffFile(mp).pages[0].shape)
                    clean = tifffile.imread(os.path.join(root, f"s{s}-{c}-clean.tif")).astype(np.float64)
                    clean = clean.reshape(out.shape)
                    rows.setdefault(c, []).append(np.mean([psnr(cl, o, off) for cl, o in zip(clean, out)]))
            print(f"{setting or '(defaults)':40s} " + " ".join(f"{np.mean(rows[c]):9.2f}" for c in CONDITIONS if c in rows),
                  flush=True)


if __name__ == "__main__":
    main()
