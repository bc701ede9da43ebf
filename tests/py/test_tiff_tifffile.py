"""tifffile (an independent reader) reads slfm's float32 BigTIFF stacks: shape, values, description."""
import json
import os
import subprocess
import tempfile

import numpy as np
import tifffile


def test_tifffile_reads_slfm_stack():
    exe = os.environ["SLFM_TEST_TIFF"]
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "stack.tif")
        subprocess.run([exe, path], check=True)
        with tifffile.TiffFile(path) as tf:
            assert tf.is_bigtiff
            data = tf.asarray()
            desc = tf.pages[0].description
        assert data.shape == (4, 6, 9)
        assert data.dtype == np.float32
        expect = (np.arange(4 * 6 * 9, dtype=np.float32) / np.float32(7.0)).reshape(4, 6, 9)
        np.testing.assert_array_equal(data, expect)
        assert json.loads(desc) == {"slfm": {"kind": "test"}}
