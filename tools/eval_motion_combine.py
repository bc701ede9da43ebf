#!/usr/bin/python3
"""Combine the volume scores of several `slfm eval-motion --volume-model ... --json F` runs on disjoint samples.

    /usr/bin/python3 tools/eval_motion_combine.py RUN1.json RUN2.json ...

Each run holds its samples' scores (`per_sample`) for every column. This pools them: per condition, the mean
PSNR and MS-SSIM against the truth of no correction, the classic TW at its best global r over the pooled
samples (by mean PSNR, as eval-motion chooses it), and each TW-Net / flow column; then every column minus no
correction and minus that classic oracle, paired on the same samples (mean +- standard error with n - 1, and
how many samples are above), as eval-motion prints them for one run.

The runs must share the preset, view size, motion and photon level and cover different seeds (refused
otherwise, naming what differs).
"""
import json
import math
import sys

MATCH = ("preset", "photons", "rigid_px", "nonrigid_px")


def fail(msg):
    sys.exit("eval_motion_combine: " + msg)


def load(paths):
    runs = []
    for p in paths:
        try:
            with open(p) as f:
                d = json.load(f)
        except (OSError, ValueError) as e:
            fail(f"{p}: {e}")
        if "volumes" not in d:
            fail(f"{p}: no volume comparison (run eval-motion with --volume-model)")
        runs.append((p, d))
    first_path, first = runs[0]
    seeds = set()
    for p, d in runs:
        for k in MATCH:
            if d.get(k) != first.get(k):
                fail(f"{p}: {k} {d.get(k)!r} differs from {first_path}'s {first.get(k)!r}")
        if d["volumes"].get("lenslets") != first["volumes"].get("lenslets"):
            fail(f"{p}: volume lenslets {d['volumes'].get('lenslets')} differ from {first_path}'s")
        run_seeds = set(range(d["seed"], d["seed"] + d["samples"]))
        if seeds & run_seeds:
            fail(f"{p}: seeds {sorted(seeds & run_seeds)} already in an earlier run")
        seeds |= run_seeds
    return runs, sorted(seeds)


def pooled(runs, condition, pick):
    """The per-sample (psnr, ms_ssim) lists of one column over all runs; pick(result) -> score or None."""
    psnr, ssim = [], []
    for p, d in runs:
        res = [r for r in d["volumes"]["results"] if r["condition"] == condition]
        if len(res) != 1:
            fail(f"{p}: condition {condition} missing")
        score = pick(res[0])
        if score is None:
            return None
        ps = score["per_sample"]
        psnr += ps["psnr"]
        ssim += ps["ms_ssim"]
    return psnr, ssim


def paired(a, b):
    diff = [x - y for x, y in zip(a, b)]
    n = len(diff)
    mean = sum(diff) / n
    se = math.sqrt(sum((x - mean) ** 2 for x in diff) / (n - 1) / n) if n > 1 else float("nan")
    return mean, se, sum(x > 0 for x in diff), n


def combine(runs):
    """{condition: (best classic r, {column: (psnr list, ms_ssim list) or None})}, columns in report order."""
    d0 = runs[0][1]
    labels = [t["label"] for t in d0["volumes"]["results"][0]["twnet"]]
    tables = {}
    for c in [r["condition"] for r in d0["volumes"]["results"]]:
        cols = {"none": pooled(runs, c, lambda r: r["none"]["truth"])}
        rs = [s["r"] for s in [r for r in d0["volumes"]["results"] if r["condition"] == c][0]["tw_sweep"]]
        best = None
        for rv in rs:
            col = pooled(runs, c, lambda r, rv=rv: next((s["truth"] for s in r["tw_sweep"] if s["r"] == rv), None))
            if col and (best is None or sum(col[0]) > sum(best[1][0])):
                best = (rv, col)
        cols["TW best r"] = best[1]
        for lab in labels:
            cols[lab] = pooled(runs, c, lambda r, lab=lab: next((t["truth"] for t in r["twnet"] if t["label"] == lab),
                                                               None))
        tables[c] = (best[0], cols)
    return tables


def main(argv):
    if len(argv) < 2:
        fail("usage: eval_motion_combine.py RUN.json [RUN.json ...]")
    runs, seeds = load(argv[1:])
    d0 = runs[0][1]
    print(f"{len(seeds)} samples (seeds {seeds[0]}..{seeds[-1]}) from {len(runs)} run(s); volumes of "
          f"{d0['volumes']['volume']} from views of {d0['volumes']['view_size']}; against the truth")
    tables = combine(runs)
    conditions = list(tables)
    labels = [t["label"] for t in d0["volumes"]["results"][0]["twnet"]]
    names = ["none", "TW best r"] + labels
    for metric, k, fmt in (("PSNR (dB)", 0, "%9.3f"), ("MS-SSIM", 1, "%9.5f")):
        print(f"{metric:<11}|" + "".join(f"{n:>12}" for n in names))
        for c in conditions:
            rbest, cols = tables[c]
            cells = []
            for n in names:
                v = cols[n]
                s = fmt % (sum(v[k]) / len(v[k])) if v else "        -"
                cells.append(f"{s:>12}")
            print(f"{c:<11}|" + "".join(cells) + f"   (best r {rbest:.1f})")
    for ref in ("none", "TW best r"):
        print(f"\npaired: each column minus {ref} on the same samples (mean +- standard error; samples above)")
        others = [n for n in names if n not in ("none", ref)]
        for metric, k, fmt in (("PSNR (dB)", 0, "%+.3f +- %.3f"), ("MS-SSIM", 1, "%+.5f +- %.5f")):
            print(f"{metric:<11}|" + "".join(f"{n:>26}" for n in others))
            for c in conditions:
                cols = tables[c][1]
                cells = []
                for n in others:
                    if not cols[n]:
                        cells.append(f"{'-':>26}")
                        continue
                    m, se, above, cnt = paired(cols[n][k], cols[ref][k])
                    cells.append(f"{(fmt % (m, se)) + f' {above:>2}/{cnt}':>26}")
                print(f"{c:<11}|" + "".join(cells))


if __name__ == "__main__":
    main(sys.argv)
