#!/usr/bin/python3
"""Plot a `slfm train-twnet` CSV log (step,loss,mse,reg,mean_r,seconds) as a PNG: loss and its MSE term
(per step, and a running mean), and the batch's mean r.

    /usr/bin/python3 tools/plot_twnet_log.py models/twnet-63x-1.4.csv -o models/twnet-63x-1.4-loss.png

Debian's matplotlib (python3-matplotlib); the running mean is over --window steps (default 200)."""
import argparse
import csv
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def running_mean(x, w):
    if len(x) < w:
        return np.arange(len(x)), x
    c = np.cumsum(np.insert(x, 0, 0.0))
    return np.arange(w - 1, len(x)), (c[w:] - c[:-w]) / w


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log")
    ap.add_argument("-o", "--output", required=True)
    ap.add_argument("--window", type=int, default=200)
    a = ap.parse_args()
    with open(a.log, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows or "loss" not in rows[0]:
        sys.exit(f"{a.log}: not a train-twnet log (no rows or no loss column)")
    step = np.array([int(r["step"]) for r in rows])
    loss = np.array([float(r["loss"]) for r in rows])
    mse = np.array([float(r["mse"]) for r in rows])
    mean_r = np.array([float(r["mean_r"]) for r in rows])
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(9, 3.2))
    ax0.plot(step, loss, lw=0.3, alpha=0.3, color="C0")
    i, m = running_mean(loss, a.window)
    ax0.plot(step[i], m, color="C0", label="loss")
    i, m = running_mean(mse, a.window)
    ax0.plot(step[i], m, color="C1", label="MSE term")
    ax0.set_yscale("log")
    ax0.set_xlabel("step")
    ax0.set_title(f"TW-Net training ({a.window}-step mean)")
    ax0.legend()
    i, m = running_mean(mean_r, a.window)
    ax1.plot(step[i], m, color="C2")
    ax1.set_xlabel("step")
    ax1.set_title("mean r of the batch")
    fig.tight_layout()
    fig.savefig(a.output, dpi=100)


if __name__ == "__main__":
    main()
