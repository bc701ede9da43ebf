"""tifffile (an independent reader) reads slfm's OME-TIFF and ImageJ volumes: axes, shape, physical sizes,
values, the uint16 scaling and our metadata; and slfm reads OME-TIFF / ImageJ files that tifffile wrote."""
import json
import os
import subprocess
import tempfile

import numpy as np
import pytest
import tifffile

TOOL = os.environ["SLFM_TEST_METRICS_TOOL"]
META = {"method": "rl", "iterations": 10, "dao": True, "views": [84, 85, 98],
        "note": "a <tricky> & \"quoted\" value, \u00b5m", "params": {"relax": 0.5}}
VOXEL = (0.12210012210012210, 0.12210012210012210, 0.2)


def volume(shape=(7, 20, 23), seed=0):
    rng = np.random.default_rng(seed)
    return (rng.random(shape) * 1000 - 50).astype(np.float32)


def write(d, data, fmt="ome", dtype="f32", voxel=VOXEL, bigtiff=False, meta=META, name="v.ome.tif"):
    src = os.path.join(d, "src.tif")
    tifffile.imwrite(src, data, photometric="minisblack")
    out = os.path.join(d, name)
    subprocess.run([TOOL, "write-volume", src, out, fmt, dtype, *map(repr, voxel), "1" if bigtiff else "0",
                    json.dumps(meta) if meta is not None else "-"], check=True)
    return out


def read_back(d, path):
    out = os.path.join(d, "back.tif")
    r = subprocess.run([TOOL, "read-volume", path, out], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout), tifffile.imread(out)


def ome_pixels_and_map(tf):
    ome = tifffile.xml2dict(tf.ome_metadata)["OME"]
    image = ome["Image"]
    assert not isinstance(image, list)
    pixels = image["Pixels"]
    mapann = ome["StructuredAnnotations"]["MapAnnotation"]
    assert mapann["Namespace"] == "slfm/reconstruction"
    m = mapann["Value"]["M"]
    entries = {e["K"]: e["value"] for e in (m if isinstance(m, list) else [m])}
    return pixels, entries


@pytest.mark.parametrize("bigtiff", [False, True])
def test_ome_float32(bigtiff):
    data = volume()
    with tempfile.TemporaryDirectory() as d:
        path = write(d, data, bigtiff=bigtiff)
        with tifffile.TiffFile(path) as tf:
            assert tf.is_ome
            assert tf.is_bigtiff == bigtiff
            s = tf.series[0]
            assert s.axes == "ZYX"
            assert s.shape == data.shape
            back = s.asarray()
            pixels, entries = ome_pixels_and_map(tf)
        assert back.dtype == np.float32
        np.testing.assert_array_equal(back, data)
        assert pixels["DimensionOrder"] == "XYZCT"
        assert pixels["Type"] == "float"
        assert (pixels["SizeZ"], pixels["SizeY"], pixels["SizeX"]) == data.shape
        assert pixels["PhysicalSizeX"] == pytest.approx(VOXEL[0], rel=1e-14)
        assert pixels["PhysicalSizeY"] == pytest.approx(VOXEL[1], rel=1e-14)
        assert pixels["PhysicalSizeZ"] == pytest.approx(VOXEL[2], rel=1e-14)
        # The schema's default unit is the micrometre; nothing else is written.
        assert "PhysicalSizeXUnit" not in pixels
        assert json.loads(entries["json"]) == META
        assert entries["method"] == "rl"
        assert json.loads(entries["views"]) == [84, 85, 98]
        assert entries["note"] == META["note"]
        info, vals = read_back(d, path)
        assert info["kind"] == "ome" and info["shape"] == list(data.shape)
        assert info["voxel_um"] == pytest.approx(list(VOXEL), rel=1e-14)
        assert info["metadata"] == META
        np.testing.assert_array_equal(vals, data)


def test_ome_uint16_scaling():
    data = volume()
    with tempfile.TemporaryDirectory() as d:
        path = write(d, data, dtype="u16")
        with tifffile.TiffFile(path) as tf:
            s = tf.series[0]
            assert s.axes == "ZYX" and s.dtype == np.uint16
            stored = s.asarray()
            pixels, entries = ome_pixels_and_map(tf)
        assert pixels["Type"] == "uint16"
        scale, offset = float(entries["uint16_scale"]), float(entries["uint16_offset"])
        lo, hi = float(data.min()), float(data.max())
        assert offset == pytest.approx(min(lo, 0.0))
        assert scale == pytest.approx((hi - offset) / 65535)
        assert stored.max() == 65535
        physical = offset + scale * stored.astype(np.float64)
        assert np.abs(physical - data).max() <= 0.5 * scale * (1 + 1e-6)
        info, vals = read_back(d, path)
        assert info["scaled"] and info["scale"] == pytest.approx(scale, rel=1e-15)
        np.testing.assert_allclose(vals, physical, rtol=1e-6, atol=1e-6 * scale)


@pytest.mark.parametrize("dtype", ["f32", "u16"])
def test_imagej_hyperstack(dtype):
    data = volume((5, 16, 18), 1)
    with tempfile.TemporaryDirectory() as d:
        path = write(d, data, fmt="imagej", dtype=dtype, voxel=(0.25, 0.3, 0.75), name="v.tif")
        with tifffile.TiffFile(path) as tf:
            assert tf.is_imagej
            ij = tf.imagej_metadata
            s = tf.series[0]
            assert s.axes == "ZYX" and s.shape == data.shape
            stored = s.asarray()
            xres = tf.pages[0].tags["XResolution"].value
            yres = tf.pages[0].tags["YResolution"].value
        assert ij["images"] == 5 and ij["slices"] == 5
        assert ij["unit"] == "micron"
        assert ij["spacing"] == pytest.approx(0.75)
        assert xres[0] / xres[1] == pytest.approx(1 / 0.25, rel=1e-6)
        assert yres[0] / yres[1] == pytest.approx(1 / 0.3, rel=1e-6)
        assert json.loads(ij["slfm"]) == META
        info, vals = read_back(d, path)
        assert info["kind"] == "imagej"
        assert info["voxel_um"] == pytest.approx([0.25, 0.3, 0.75], rel=1e-6)
        assert info["metadata"] == META
        if dtype == "f32":
            np.testing.assert_array_equal(stored, data)
            np.testing.assert_array_equal(vals, data)
        else:
            assert ij["cf"] == 0 and ij["c1"] > 0
            physical = ij["c0"] + ij["c1"] * stored.astype(np.float64)
            assert np.abs(physical - data).max() <= 0.5 * ij["c1"] * (1 + 1e-6)
            np.testing.assert_allclose(vals, physical, rtol=1e-6, atol=1e-6 * ij["c1"])


def test_no_metadata_and_unknown_voxel():
    data = volume((3, 12, 12), 2)
    with tempfile.TemporaryDirectory() as d:
        path = write(d, data, voxel=(0, 0, 0), meta=None)
        with tifffile.TiffFile(path) as tf:
            assert tf.is_ome and tf.series[0].axes == "ZYX"
            pixels = tifffile.xml2dict(tf.ome_metadata)["OME"]["Image"]["Pixels"]
        assert "PhysicalSizeX" not in pixels
        info, vals = read_back(d, path)
        assert info["voxel_um"] == [0, 0, 0] and info["metadata"] is None
        np.testing.assert_array_equal(vals, data)


def test_reads_tifffile_written_files():
    data = volume((6, 14, 15), 3)
    with tempfile.TemporaryDirectory() as d:
        ome = os.path.join(d, "tf.ome.tif")
        tifffile.imwrite(ome, data, metadata={"axes": "ZYX", "PhysicalSizeX": 0.5, "PhysicalSizeY": 0.6,
                                              "PhysicalSizeZ": 2.0, "PhysicalSizeZUnit": "nm"})
        info, vals = read_back(d, ome)
        assert info["kind"] == "ome"
        assert info["voxel_um"] == pytest.approx([0.5, 0.6, 0.002])
        np.testing.assert_array_equal(vals, data)
        ij = os.path.join(d, "tf_ij.tif")
        tifffile.imwrite(ij, data, imagej=True, resolution=(1 / 0.4, 1 / 0.4),
                         metadata={"axes": "ZYX", "spacing": 1.5, "unit": "um"})
        info, vals = read_back(d, ij)
        assert info["kind"] == "imagej"
        assert info["voxel_um"] == pytest.approx([0.4, 0.4, 1.5], rel=1e-6)
        np.testing.assert_array_equal(vals, data)
        # Several channels: a clear error, not a silently wrong volume.
        multi = os.path.join(d, "czyx.ome.tif")
        tifffile.imwrite(multi, np.stack([data, data]), metadata={"axes": "CZYX"})
        r = subprocess.run([TOOL, "read-volume", multi, os.path.join(d, "x.tif")], capture_output=True, text=True)
        assert r.returncode == 1 and "2 channels" in r.stderr


def test_bad_metadata_and_values_rejected():
    data = volume((2, 8, 8), 4)
    with tempfile.TemporaryDirectory() as d:
        src = os.path.join(d, "src.tif")
        tifffile.imwrite(src, data, photometric="minisblack")
        out = os.path.join(d, "v.ome.tif")
        r = subprocess.run([TOOL, "write-volume", src, out, "ome", "f32", "0.1", "0.1", "0.2", "0", "[1, 2]"],
                           capture_output=True, text=True)
        assert r.returncode == 1 and "volume metadata" in r.stderr and not os.path.exists(out)
        bad = data.copy()
        bad[1, 2, 3] = np.inf
        tifffile.imwrite(src, bad, photometric="minisblack")
        r = subprocess.run([TOOL, "write-volume", src, out, "ome", "f32", "0.1", "0.1", "0.2", "0", "-"],
                           capture_output=True, text=True)
        assert r.returncode == 1 and "(z 1, y 2, x 3)" in r.stderr and not os.path.exists(out)
        assert os.listdir(d) == ["src.tif"]  # no temporary left behind
