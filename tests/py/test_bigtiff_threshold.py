"""A volume past 4 GiB through slfm's OME-TIFF writer (recon/ome_tiff.c -> recon/tiff_io.c, the path
reconstructions take, with its defaults: float32, no compression, BigTIFF not forced) becomes a BigTIFF
that tifffile (an independent reader) reads: shape, dtype, the values of the first, a middle and the last
plane, and data offsets beyond 2**32 (a classic TIFF's 32-bit offsets cannot reach them). The write is
atomic: nothing but the finished file appears, and a write that fails part-way (the file size limit
RLIMIT_FSIZE hit at 256 MiB, so write() fails with EFBIG) leaves neither a partial file nor its temporary,
and the previous file at the destination intact.

Runs alone (meson: is_parallel false), not in the sanitizer build: it needs ~4.3 GB of memory and
writes ~5 GiB to a temporary directory on disk (not /dev/shm), deleted at the end."""
import os
import resource
import shutil
import signal
import subprocess
import tempfile

import numpy as np
import tifffile

TOOL = os.environ["SLFM_TEST_METRICS_TOOL"]
# 1025 planes of 1024 x 1024 float32: 4 GiB + 4 MiB, over the writer's 3.9 GB switch and over 2**32 bytes.
DEPTH, HEIGHT, WIDTH = 1025, 1024, 1024


def expected_plane(z):
    y, x = np.mgrid[0:HEIGHT, 0:WIDTH]
    return ((7 * z + 3 * y + x) % 65521).astype(np.float32)


def disk_tmpdir():
    base = os.environ.get("SLFM_BIG_TMPDIR") or "/var/tmp"
    if not os.path.isdir(base):
        base = None
    return tempfile.TemporaryDirectory(prefix="slfm-bigtiff-", dir=base)


def test_volume_past_4_gib_is_bigtiff_read_by_tifffile():
    with disk_tmpdir() as d:
        free = shutil.disk_usage(d).free
        assert free > 6 * 2**30, f"{d}: need 6 GiB free on disk, have {free / 2**30:.1f} GiB"
        out = os.path.join(d, "big.ome.tif")
        r = subprocess.run([TOOL, "write-pattern", out, str(DEPTH), str(HEIGHT), str(WIDTH)],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        assert os.listdir(d) == ["big.ome.tif"]  # the temporary was renamed, nothing else left
        size = os.path.getsize(out)
        pixel_bytes = DEPTH * HEIGHT * WIDTH * 4
        assert pixel_bytes > 2**32
        assert pixel_bytes <= size < pixel_bytes + 2**22  # + the OME-XML and 1025 directories
        with tifffile.TiffFile(out) as tf:
            assert tf.is_bigtiff
            assert tf.is_ome
            assert len(tf.pages) == DEPTH
            s = tf.series[0]
            assert s.axes == "ZYX"
            assert s.shape == (DEPTH, HEIGHT, WIDTH)
            assert s.dtype == np.float32
            for z in (0, 1, DEPTH // 2, DEPTH - 2, DEPTH - 1):
                page = tf.pages[z]
                assert page.compression == 1  # none: the writer's default for volumes
                assert page.shape == (HEIGHT, WIDTH)
                np.testing.assert_array_equal(page.asarray(), expected_plane(z))
            last = tf.pages[DEPTH - 1]
            assert min(last.dataoffsets) > 2**32
            assert max(o + n for o, n in zip(last.dataoffsets, last.databytecounts)) <= size
            # the pages are in order and contiguous enough that no offset wrapped around 2**32
            firsts = [tf.pages[z].dataoffsets[0] for z in range(0, DEPTH - 1, 64)] + [last.dataoffsets[0]]
            assert all(b > a for a, b in zip(firsts, firsts[1:]))
        os.remove(out)
        assert os.listdir(d) == []


def limit_file_size():
    # Ignored SIGXFSZ is inherited across exec: write() then fails with EFBIG instead of killing the tool.
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (2**28, 2**28))


def test_failed_big_write_leaves_no_partial_file():
    with disk_tmpdir() as d:
        out = os.path.join(d, "big.ome.tif")
        with open(out, "wb") as f:
            f.write(b"previous file")
        r = subprocess.run([TOOL, "write-pattern", out, str(DEPTH), str(HEIGHT), str(WIDTH)],
                           capture_output=True, text=True, preexec_fn=limit_file_size)
        assert r.returncode == 1, (r.returncode, r.stderr)
        line = r.stderr.strip().splitlines()[-1]
        assert line.startswith("error: ") and "big.ome.tif" in line, r.stderr
        assert os.listdir(d) == ["big.ome.tif"], os.listdir(d)  # the temporary was removed
        with open(out, "rb") as f:
            assert f.read() == b"previous file"
