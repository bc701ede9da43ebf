#!/usr/bin/python3
"""SeReNet in PyTorch (Debian's python3-torch, CPU) on the same patch as `slfm bench serenet`, with the
same thread count, and the ratio of the two measured in this run.

    /usr/bin/python3 tools/bench_serenet_torch.py [--threads N] [--depth 101] [--size 99] [--repeats 3]
                                                  [--slfm build/daemon/slfm | --no-slfm]

Times the whole inference as the reference does it (1 % quantile subtraction, grid_sample depth
decomposition, the network, the final resize, clamp, x100) under torch.no_grad(), median of the timed
runs after one warm-up. Both programs get the same OMP_WAIT_POLICY (passive unless set, as slfm uses).
"""
import argparse
import os
import re
import statistics
import subprocess
import sys
import time


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--depth", type=int, default=101)
    ap.add_argument("--size", type=int, default=99)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--slfm", default=os.path.join(os.path.dirname(__file__), "..", "build", "daemon", "slfm"))
    ap.add_argument("--no-slfm", action="store_true")
    a = ap.parse_args()
    os.environ.setdefault("OMP_WAIT_POLICY", "passive")
    os.environ["OMP_NUM_THREADS"] = str(a.threads)
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "py"))
    import torch
    import serenet_torch_ref as ref
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    net = ref.SeReNet(49).eval()
    g = torch.Generator().manual_seed(1)
    views = 100 + 20 * torch.randn(49, a.size, a.size, generator=g)
    z = (torch.arange(a.depth, dtype=torch.float32) - a.depth // 2) / max(a.depth // 2, 1)
    k = torch.arange(49, dtype=torch.float32)
    shift = torch.stack([3 * z[None, :] * ((k % 7) - 3)[:, None] / 3, 3 * z[None, :] * ((k // 7) - 3)[:, None] / 3], -1)
    load = os.getloadavg()[0]
    print(f"torch {torch.__version__}: 49 x {a.depth} x {a.size} x {a.size} patch, {torch.get_num_threads()} threads, "
          f"OMP_WAIT_POLICY={os.environ['OMP_WAIT_POLICY']}, load average {load:.2f} at start")
    times = []
    with torch.no_grad():
        for i in range(a.repeats + 1):
            t0 = time.perf_counter()
            out = ref.reconstruct(net, views, shift)
            t = time.perf_counter() - t0
            if i:
                times.append(t)
                print(f"  run {i}: {t:.3f} s")
    med = statistics.median(times)
    print(f"torch seconds per patch (median of {a.repeats}): {med:.3f}  (output {tuple(out.shape)})")
    if a.no_slfm:
        return 0
    r = subprocess.run([a.slfm, "bench", "serenet", "--threads", str(a.threads), "--depth", str(a.depth),
                        "--size", str(a.size), "--repeats", str(a.repeats), "--no-peak"],
                       capture_output=True, text=True, check=True)
    m = re.search(r"seconds per patch \(median of \d+\): ([0-9.]+)", r.stdout)
    ours = float(m.group(1))
    print(f"slfm seconds per patch (median of {a.repeats}): {ours:.3f}")
    print(f"ratio torch / slfm: {med / ours:.1f}x   (load average {os.getloadavg()[0]:.2f} at the end; "
          f"a shared machine makes both noisy)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
