"""slfm's bilinear resize matches torch.nn.functional.interpolate(align_corners=False) to float precision,
for downsampling (429 -> 99), x2 upsampling and the 396 -> 429 resize SeReNet ends with."""
import os
import subprocess
import tempfile

import numpy as np
import tifffile
import torch
import pytest


@pytest.mark.parametrize("shape,out", [((3, 429, 429), (99, 99)), ((2, 99, 98), (198, 196)),
                                       ((1, 396, 396), (429, 429)), ((2, 17, 5), (4, 23))])
def test_resize_matches_torch(shape, out):
    exe = os.environ["SLFM_TEST_RESAMPLE_TOOL"]
    rng = np.random.default_rng(sum(shape) + sum(out))
    x = rng.standard_normal(shape).astype(np.float32)
    with tempfile.TemporaryDirectory() as d:
        src, dst = os.path.join(d, "in.tif"), os.path.join(d, "out.tif")
        tifffile.imwrite(src, x, photometric="minisblack")
        subprocess.run([exe, src, str(out[0]), str(out[1]), dst], check=True)
        got = tifffile.imread(dst).reshape((shape[0],) + out)
    ref = torch.nn.functional.interpolate(torch.from_numpy(x)[None], size=out, mode="bilinear",
                                          align_corners=False)[0].numpy()
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-6)
