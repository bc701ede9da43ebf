"""The torch baseline of tests/bench_twnet.c: the same TW-Net (tests/py/twnet_torch.py) on the same
number of views, batched 13 at a time as the reference inference does, with the same thread count."""
import argparse
import os
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(__file__))
import twnet_torch as tt  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--views", type=int, default=169)
    ap.add_argument("--size", type=int, default=459)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--batch", type=int, default=13)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    model = tt.TWNet().eval()
    h = a.size // 3
    x = torch.rand(a.views, 9, h, h)
    best = float("inf")
    with torch.no_grad():
        model(x[:1])
        for _ in range(a.reps):
            t0 = time.perf_counter()
            for b in range(0, a.views, a.batch):
                model(x[b:b + a.batch])
            best = min(best, time.perf_counter() - t0)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch {a.batch}")
    print(f"torch network seconds: {best:.3f}")


if __name__ == "__main__":
    main()
