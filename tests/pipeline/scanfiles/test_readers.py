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
        f"{path}: 4803 bytes is not a whole number of 4-float32 points (x,y,z,intensity, 16 bytes each: "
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


# ------------------------------------------------------------------ field names: case and --fields
def _upper_pcd(path, pts):
    """A PCD with PDAL's upper-case names (X Y Z Intensity), written by pypcd4."""
    PointCloud.from_points(pts, ("X", "Y", "Z", "Intensity"), (np.float32,) * 4).save(path)


def test_upper_case_pcd_fields_are_read(tmp_path):
    pts = _xyzi()
    _upper_pcd(tmp_path / "pdal.pcd", pts)
    scan = read_scan_file(tmp_path / "pdal.pcd")
    assert scan.points.dtype.names == ("x", "y", "z", "intensity")
    _check(scan, pts, pts[:, 3])
    assert scan.fields_from == "header"


def test_upper_case_structured_npy_is_read(tmp_path):
    pts = _xyzi()
    rec = np.zeros(N, dtype=[("X", "f4"), ("Y", "f4"), ("Z", "f4"), ("Intensity", "f4")])
    for k, n in enumerate(rec.dtype.names):
        rec[n] = pts[:, k]
    np.save(tmp_path / "pdal.npy", rec)
    _check(read_scan_file(tmp_path / "pdal.npy"), pts, pts[:, 3])


def test_fields_rename_a_header_format(tmp_path):
    """--fields maps names for PCD, PLY and structured .npy: NAME=FIELD, or the fields in order."""
    pts = _xyzi()
    rec = np.zeros(
        N, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("scalar_Refl", "f4"), ("intensity", "f4")]
    )
    for k, n in enumerate(("x", "y", "z", "scalar_Refl")):
        rec[n] = pts[:, k]
    PlyData([PlyElement.describe(rec, "vertex")]).write(str(tmp_path / "cc.ply"))
    np.save(tmp_path / "cc.npy", rec)
    _upper_pcd(tmp_path / "pdal.pcd", pts)
    for name in ("cc.ply", "cc.npy"):
        # the file's own (zero) intensity gives way to the renamed field
        scan = read_scan_file(tmp_path / name, fields=parse_fields("intensity=SCALAR_REFL"))
        assert scan.points.dtype.names == ("x", "y", "z", "intensity")
        _check(scan, pts, pts[:, 3])
        assert scan.fields_from == "header, --fields"
    scan = read_scan_file(tmp_path / "pdal.pcd", fields=parse_fields("x,y,z,_"))
    assert scan.points.dtype.names == ("x", "y", "z")
    with pytest.raises(InputError, match=r"lists 3 names, but the file has 4 fields \(X, Y, Z, Intensity\)"):
        read_scan_file(tmp_path / "pdal.pcd", fields=parse_fields("x,y,z"))
    with pytest.raises(InputError, match="'refl', which is not a field of the file"):
        read_scan_file(tmp_path / "pdal.pcd", fields=parse_fields("intensity=refl"))


def test_renames_are_refused_where_there_is_no_header(tmp_path):
    _xyzi().tofile(tmp_path / "000000.bin")
    with pytest.raises(InputError, match=r"no header.*x,y,z,intensity,_"):
        read_scan_file(tmp_path / "000000.bin", fields=parse_fields("intensity=i"))
    with pytest.raises(InputError, match="mixes"):
        parse_fields("x,y,z,intensity=i")
    assert parse_fields(" intensity = Reflectance ") == ("intensity=Reflectance",)


def test_a_file_without_x_names_the_way_out(tmp_path):
    rec = np.zeros(N, dtype=[("east", "f4"), ("y", "f4"), ("z", "f4")])
    np.save(tmp_path / "e.npy", rec)
    with pytest.raises(
        InputError, match=r"no x field \(fields: east, y, z\); name the field with --fields x=FIELD"
    ):
        read_scan_file(tmp_path / "e.npy")
    assert read_scan_file(tmp_path / "e.npy", fields=parse_fields("x=east")).points.dtype.names[0] == "x"


# ---------------------------------------------------------------------------------------- LAS maps
def _las(path, xyz, intensity, offsets=(0.0, 0.0, 0.0), **extra):
    header = laspy.LasHeader(point_format=1, version="1.2")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.array(offsets)
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    las.intensity = intensity
    for name, values in extra.items():
        las[name] = values
    las.write(path)


def test_las_in_map_coordinates_is_recentred_in_float64(tmp_path):
    """UTM coordinates (500 km, 4,100 km) would round to 0.25 m in float32: they are recentred."""
    local = np.round(RNG.normal(scale=10.0, size=(N, 3)), 3)
    utm = local + np.array([500_123.0, 4_100_456.0, 0.0])
    _las(tmp_path / "tile.las", utm, RNG.integers(0, 65536, N), offsets=(500_000.0, 4_100_000.0, 0.0))
    scan = read_scan_file(tmp_path / "tile.las")
    ox, oy, oz = scan.origin
    assert oz == 0.0 and abs(ox - 500_123) < 30 and abs(oy - 4_100_456) < 30
    np.testing.assert_allclose(
        scan.points["x"].astype(np.float64) + ox, utm[:, 0], rtol=0, atol=1e-3
    )  # mm, not 0.25 m
    np.testing.assert_allclose(scan.points["y"].astype(np.float64) + oy, utm[:, 1], rtol=0, atol=1e-3)
    assert np.abs(scan.points["x"]).max() < 100
    assert len(scan.notes) == 1
    assert scan.notes[0].startswith(
        f"tile.las: map coordinates, recentred: ({ox:.0f}, {oy:.0f}, 0) m subtracted"
    )
    assert "not around a sensor" in scan.notes[0]


def test_a_sensor_frame_las_is_not_moved(tmp_path):
    pts = _xyzi()
    _las(tmp_path / "scan.las", pts[:, :3], RNG.integers(0, 65536, N))
    scan = read_scan_file(tmp_path / "scan.las")
    assert scan.origin == (0.0, 0.0, 0.0) and scan.notes == ()
    _check(scan, pts)


def test_las_intensity_in_the_8_bit_range_is_read_as_8_bit(tmp_path):
    """0..255 in the 16-bit field would reach the network as at most 0.004: divided by 255 instead."""
    pts = _xyzi()
    raw = RNG.integers(0, 256, N).astype(np.uint16)
    _las(tmp_path / "scan.las", pts[:, :3], raw)
    scan = read_scan_file(tmp_path / "scan.las")
    np.testing.assert_allclose(scan.points["intensity"], raw / 255.0, atol=1e-6)
    assert scan.notes == ("scan.las: LAS intensity within 0..255 in its 16-bit field: read as 8-bit (/255)",)


def test_las_fields_take_another_dimension(tmp_path):
    pts = _xyzi()
    user = RNG.integers(0, 256, N).astype(np.uint8)
    _las(tmp_path / "scan.las", pts[:, :3], np.zeros(N, np.uint16), user_data=user)
    scan = read_scan_file(tmp_path / "scan.las", fields=parse_fields("intensity=User_Data"))
    assert scan.points["intensity"].dtype == np.uint8  # its own type: the labeller's rule reads 8-bit
    np.testing.assert_array_equal(scan.points["intensity"], user)
    with pytest.raises(InputError, match="NAME=DIMENSION"):
        read_scan_file(tmp_path / "scan.las", fields=parse_fields("x,y,z,intensity"))
    with pytest.raises(InputError, match="'gps', which is not a dimension"):
        read_scan_file(tmp_path / "scan.las", fields=parse_fields("intensity=gps"))
