#!/usr/bin/python3
"""Convert a PyTorch SeReNet checkpoint to slfm's model file (safetensors, float32).

Accepts a plain state dict or the reference trainer's {'model': {'sd': state_dict, ...}}; a 'module.'
prefix (DataParallel) is stripped. Every tensor of the published network must be present with its
exact shape (fusion.0 ... fusion.18, weight [cout][cin][3][3][3] and bias [cout]) and nothing else.

    /usr/bin/python3 tools/convert_checkpoint.py epoch-800.pth model.safetensors --trained yes \
        [--preset 63x-1.4] [--nnum 13] [--scan 3] [--views 84,85,...]

--trained is required: 'yes' for a trained model, 'no' for random or test weights (slfm recon refuses
those unless told --allow-untrained). The view list defaults to slfm's spiral order for nnum and the
model's input channel count (the optics' r^2 <= 16 selection for 49 views at nnum 13).
"""
import argparse
import json
import struct
import sys

SEQ = [0, 2, 4, 6, 9, 11, 14, 16, 18]
OUT = [64, 32, 32, 16, 16, 8, 8, 4, 1]


def expected_shapes(nviews):
    shapes = {}
    cin = nviews
    for idx, cout in zip(SEQ, OUT):
        shapes[f"fusion.{idx}.weight"] = (cout, cin, 3, 3, 3)
        shapes[f"fusion.{idx}.bias"] = (cout,)
        cin = cout
    return shapes


def default_views(nnum, count):
    """slfm's view order (recon/views.h): views with u^2 + v^2 <= r^2 along a clockwise square spiral from
    (0, 0) whose first step is (0, +1); r is the smallest radius giving `count` views."""
    c = nnum // 2
    order, u, v = [(0, 0)], 0, 0
    dirs = [(0, 1), (1, 0), (0, -1), (-1, 0)]
    step, k = 1, 0
    while len(order) < nnum * nnum:
        for _ in range(2):
            du, dv = dirs[k % 4]
            for _ in range(step):
                u, v = u + du, v + dv
                if abs(u) <= c and abs(v) <= c:
                    order.append((u, v))
            k += 1
        step += 1
    for r2 in range(0, 2 * c * c + 1):
        sel = [(u + c) * nnum + (v + c) for u, v in order if u * u + v * v <= r2]
        if len(sel) == count:
            return sel
    raise SystemExit(f"convert_checkpoint: no disc of views has {count} views at nnum {nnum}; give --views")


def write_safetensors(path, tensors, metadata):
    header = {"__metadata__": metadata}
    blobs, offset = [], 0
    for name, arr in tensors:
        data = arr.astype("<f4").tobytes()
        header[name] = {"dtype": "F32", "shape": list(arr.shape), "data_offsets": [offset, offset + len(data)]}
        blobs.append(data)
        offset += len(data)
    text = json.dumps(header, separators=(",", ":"), sort_keys=True).encode()
    text += b" " * ((8 - len(text) % 8) % 8)
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(struct.pack("<Q", len(text)))
        f.write(text)
        for b in blobs:
            f.write(b)
    import os
    os.replace(tmp, path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint")
    ap.add_argument("output")
    ap.add_argument("--trained", choices=["yes", "no"], required=True)
    ap.add_argument("--preset", default="63x-1.4")
    ap.add_argument("--nnum", type=int, default=13)
    ap.add_argument("--scan", type=int, default=3)
    ap.add_argument("--views", default=None, help="comma-separated page indices in channel order")
    ap.add_argument("--negative-slope", type=float, default=0.1)
    a = ap.parse_args(argv)

    import torch
    ck = torch.load(a.checkpoint, map_location="cpu")
    if isinstance(ck, dict) and "model" in ck and isinstance(ck["model"], dict) and "sd" in ck["model"]:
        sd = ck["model"]["sd"]
    elif isinstance(ck, dict) and "state_dict" in ck:
        sd = ck["state_dict"]
    else:
        sd = ck
    if not isinstance(sd, dict):
        raise SystemExit(f"convert_checkpoint: {a.checkpoint}: no state dict found")
    sd = {(k[7:] if k.startswith("module.") else k): v for k, v in sd.items()}
    w0 = sd.get("fusion.0.weight")
    if w0 is None:
        raise SystemExit(f"convert_checkpoint: {a.checkpoint}: missing tensor 'fusion.0.weight'")
    nviews = int(w0.shape[1])
    shapes = expected_shapes(nviews)
    for name, shape in shapes.items():
        if name not in sd:
            raise SystemExit(f"convert_checkpoint: {a.checkpoint}: missing tensor '{name}'")
        if tuple(sd[name].shape) != shape:
            raise SystemExit(f"convert_checkpoint: {a.checkpoint}: tensor '{name}' has shape "
                             f"{list(sd[name].shape)}, expected {list(shape)}")
    extra = sorted(set(sd) - set(shapes))
    if extra:
        raise SystemExit(f"convert_checkpoint: {a.checkpoint}: unexpected tensor '{extra[0]}'")
    tensors = []
    for name in shapes:
        t = sd[name].detach().to(torch.float32).contiguous().numpy()
        if not (abs(t) < float("inf")).all():
            raise SystemExit(f"convert_checkpoint: {a.checkpoint}: tensor '{name}' has non-finite values")
        tensors.append((name, t))
    views = [int(x) for x in a.views.split(",")] if a.views else default_views(a.nnum, nviews)
    if len(views) != nviews:
        raise SystemExit(f"convert_checkpoint: --views lists {len(views)} views, the model has {nviews}")
    meta = {"format": "slfm-serenet", "version": "1", "preset": a.preset, "nnum": str(a.nnum),
            "scan": str(a.scan), "negative_slope": repr(a.negative_slope), "scaling": "reference",
            "trained": "true" if a.trained == "yes" else "false", "views": json.dumps(views, separators=(",", ":"))}
    write_safetensors(a.output, tensors, meta)
    print(f"{a.output}: {len(tensors)} tensors, {sum(t.size for _, t in tensors)} parameters, {nviews} views")


if __name__ == "__main__":
    sys.exit(main())
