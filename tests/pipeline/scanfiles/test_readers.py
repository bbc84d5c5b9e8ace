"""Every scan-file format, written with its real library (or its documented layout), read back."""

from __future__ import annotations

import laspy
import numpy as np
import pytest
from plyfile import PlyData, PlyElement
from pypcd4 import Encoding, PointCloud

from harpnext.errors import InputError
from pipeline.scanfiles import format_of, read_scan_file
from pipeline.scanfiles.base import parse_fields

RNG = np.random.default_rng(7)
N = 300


def _xyzi() -> np.ndarray:
    pts = np.zeros((N, 4), dtype=np.float32)
    pts[:, :3] = np.round(RNG.normal(scale=10.0, size=(N, 3)), 2)
    pts[:, 3] = RNG.integers(0, 100, N) / 100.0
    return pts


def _check(scan, pts, intensity=None):
    for k, name in enumerate(("x", "y", "z")):
        np.testing.assert_allclose(scan.points[name], pts[:, k], rtol=0, atol=1e-3)
    if intensity is not None:
        np.testing.assert_allclose(scan.points["intensity"], intensity, atol=1e-4)


def test_format_by_suffix(tmp_path):
    assert format_of(tmp_path / "a__LIDAR_TOP__1.pcd.bin") == "nuscenes-bin"
    assert format_of(tmp_path / "000001.bin") == "kitti-bin"
    assert format_of(tmp_path / "x.LAZ") == "las"
    assert format_of(tmp_path / "x.txt") is None


def test_kitti_bin_and_custom_fields(tmp_path):
    pts = _xyzi()
    pts.tofile(tmp_path / "000000.bin")
    scan = read_scan_file(tmp_path / "000000.bin")
    _check(scan, pts, pts[:, 3])
    assert scan.fields_from == "default layout"
    # the same bytes read as 2 points-of-8-floats fail loudly, not silently
    with pytest.raises(InputError, match="--fields"):
        read_scan_file(tmp_path / "000000.bin", fields=parse_fields("x,y,z,intensity,_,_,_"))
    six = np.concatenate([pts, pts[:, :2]], axis=1)
    six.tofile(tmp_path / "000001.bin")
    scan = read_scan_file(tmp_path / "000001.bin", fields=parse_fields("x,y,z,intensity,ring,_"))
    assert scan.points.dtype.names == ("x", "y", "z", "intensity", "ring")
    assert scan.fields_from == "--fields"


def test_stray_bytes_after_the_last_point_are_refused(tmp_path):
    """A size that is no multiple of the point size is refused, not read with the tail dropped."""
    path = tmp_path / "000002.bin"
    path.write_bytes(_xyzi().tobytes() + b"\x00\x01\x02")  # 3 bytes: np.fromfile would drop them
    with pytest.raises(InputError) as err:
        read_scan_file(path)
    assert str(err.value) == (
        f"{path}: 4803 bytes is not a whole number of 16-byte points (4 float32: x,y,z,intensity; "
        "3 bytes left over); pass --fields with the file's layout"
    )
    assert "\n" not in str(err.value)


def test_nuscenes_pcd_bin_has_ring(tmp_path):
    pts = np.concatenate([_xyzi(), RNG.integers(0, 32, (N, 1)).astype(np.float32)], axis=1)
    pts[:, 3] *= 255
    path = tmp_path / "n008__LIDAR_TOP__1533151603547590.pcd.bin"
    pts.tofile(path)
    scan = read_scan_file(path)
    _check(scan, pts, pts[:, 3])
    assert scan.points["ring"].dtype == np.uint16
    np.testing.assert_array_equal(scan.points["ring"], pts[:, 4].astype(np.uint16))


def test_bad_field_spec():
    with pytest.raises(InputError, match="lacks z"):
        parse_fields("x,y,intensity")


@pytest.mark.parametrize("encoding", [Encoding.ASCII, Encoding.BINARY, Encoding.BINARY_COMPRESSED])
def test_pcd_every_encoding(tmp_path, encoding):
    pts = _xyzi()
    pts[: N // 2] = pts[0]  # compressible, so pypcd4 really writes binary_compressed
    path = tmp_path / "scan.pcd"
    PointCloud.from_xyzi_points(pts).save(path, encoding=encoding)
    assert f"DATA {encoding.value}".encode() in path.read_bytes()[:400]
    scan = read_scan_file(path)
    _check(scan, pts, pts[:, 3])
    assert scan.fields_from == "header"


def test_ply_binary_and_ascii(tmp_path):
    pts = _xyzi()
    rec = np.empty(N, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("intensity", "f4"), ("ring", "u2")])
    rec["x"], rec["y"], rec["z"], rec["intensity"] = pts.T
    rec["ring"] = np.arange(N) % 16
    for text in (False, True):
        path = tmp_path / f"scan{int(text)}.ply"
        PlyData([PlyElement.describe(rec, "vertex")], text=text).write(str(path))
        scan = read_scan_file(path)
        _check(scan, pts, pts[:, 3])
        np.testing.assert_array_equal(scan.points["ring"], rec["ring"])


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_las_and_laz_intensity_is_16_bit(tmp_path, suffix):
    pts = _xyzi()
    header = laspy.LasHeader(point_format=1, version="1.2")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.zeros(3)
    las = laspy.LasData(header)
    las.x, las.y, las.z = pts[:, 0], pts[:, 1], pts[:, 2]
    raw = RNG.integers(0, 65536, N).astype(np.uint16)
    las.intensity = raw
    path = tmp_path / f"scan{suffix}"
    las.write(path)
    if suffix == ".laz":
        assert laspy.read(path).header.are_points_compressed
    scan = read_scan_file(path)
    _check(scan, pts, raw / 65535.0)


def test_npy_and_npz(tmp_path):
    pts = _xyzi()
    np.save(tmp_path / "a.npy", pts)
    _check(read_scan_file(tmp_path / "a.npy"), pts, pts[:, 3])
    np.savez(tmp_path / "b.npz", points=pts, other=np.zeros(3))
    _check(read_scan_file(tmp_path / "b.npz"), pts, pts[:, 3])
    np.savez(tmp_path / "c.npz", a=pts, b=pts)
    with pytest.raises(InputError, match="points"):
        read_scan_file(tmp_path / "c.npz")
    rec = np.zeros(N, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    np.save(tmp_path / "d.npy", rec)
    assert read_scan_file(tmp_path / "d.npy").points.dtype.names == ("x", "y", "z")


def test_corrupt_files_are_input_errors(tmp_path):
    for name in ("bad.pcd", "bad.ply", "bad.las", "bad.npy"):
        (tmp_path / name).write_bytes(b"\x00garbage\xff" * 5)
        with pytest.raises(InputError):
            read_scan_file(tmp_path / name)
