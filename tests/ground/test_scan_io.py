"""Reading a scan file: every format and encoding gives back the same points, x, y, z are found by name
whatever the other fields, NaN points are dropped and counted, and every bad file is a TerrainError
that says which file and what is wrong with it."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from pypcd4 import Encoding, PointCloud

from controller.ground.scan_io import file_sha256, read_points
from controller.terrain import TerrainError
from sim.scan_synth import write_pcd, write_ply


@pytest.fixture(scope="module")
def cloud() -> np.ndarray:
    rng = np.random.default_rng(7)
    return rng.uniform([-0.5, -0.5, -0.1], [0.5, 0.5, 0.1], (300, 3))


def _as_float32(xyz: np.ndarray) -> np.ndarray:
    return xyz.astype(np.float32).astype(np.float64)


WRITERS = {
    "pcd-ascii": lambda p, xyz: write_pcd(p, xyz, "ascii", extra_fields=False),
    "pcd-ascii+fields": lambda p, xyz: write_pcd(p, xyz, "ascii", extra_fields=True),
    "pcd-binary": lambda p, xyz: write_pcd(p, xyz, "binary", extra_fields=False),
    "pcd-binary+fields": lambda p, xyz: write_pcd(p, xyz, "binary", extra_fields=True),
    "pcd-binary_compressed": lambda p, xyz: write_pcd(p, xyz, "binary_compressed", extra_fields=False),
    "pcd-binary_compressed+fields": lambda p, xyz: write_pcd(p, xyz, "binary_compressed", extra_fields=True),
    "ply-ascii": lambda p, xyz: write_ply(p, xyz, binary=False),
    "ply-binary": lambda p, xyz: write_ply(p, xyz, binary=True),
}


@pytest.mark.parametrize("kind", sorted(WRITERS))
def test_every_format_reads_back_the_same_points(tmp_path, cloud, kind):
    path = tmp_path / f"scan.{kind[:3]}"
    WRITERS[kind](path, cloud)
    scan = read_points(path)
    assert scan.format == kind.split("+")[0]
    assert scan.xyz_m.dtype == np.float64 and scan.xyz_m.shape == cloud.shape
    assert (scan.points_read, scan.non_finite_dropped) == (len(cloud), 0)
    # float32 in the file; ascii PCD prints 10 decimals, so within a float32 step of the value
    np.testing.assert_allclose(scan.xyz_m, _as_float32(cloud), rtol=1e-6, atol=1e-9)
    assert scan.path == str(path)


def test_x_y_z_are_taken_by_name_in_any_field_order(tmp_path, cloud):
    n = len(cloud)
    fields = ("intensity", "curvature", "normal_x", "normal_y", "normal_z", "x", "y", "z")
    columns = [np.full(n, 7.0), np.full(n, 0.5), np.zeros(n), np.zeros(n), np.ones(n),
               cloud[:, 0], cloud[:, 1], cloud[:, 2]]
    pcd = tmp_path / "reordered.pcd"
    PointCloud.from_points(columns, fields, (np.float32,) * len(fields)).save(pcd, encoding=Encoding.BINARY)
    np.testing.assert_allclose(read_points(pcd).xyz_m, _as_float32(cloud), rtol=1e-7)
    ply = tmp_path / "reordered.ply"
    write_ply(ply, cloud, binary=True, extra_fields=True)  # properties: intensity z y x
    np.testing.assert_allclose(read_points(ply).xyz_m, _as_float32(cloud), rtol=1e-7)


@pytest.mark.parametrize("encoding", ["ascii", "binary", "binary_compressed"])
def test_nan_points_are_dropped_and_counted(tmp_path, cloud, encoding):
    path = tmp_path / "holes.pcd"
    write_pcd(path, cloud, encoding, extra_fields=True, nan_points=11, seed=3)
    scan = read_points(path)
    assert (scan.points_read, scan.non_finite_dropped) == (len(cloud) + 11, 11)
    np.testing.assert_allclose(scan.xyz_m, _as_float32(cloud), rtol=1e-6, atol=1e-9)  # order kept


def test_an_infinite_coordinate_counts_as_non_finite(tmp_path, cloud):
    bad = cloud.copy()
    bad[[4, 9], [0, 2]] = [np.inf, -np.inf]
    path = tmp_path / "inf.ply"
    write_ply(path, bad)
    scan = read_points(path)
    assert (scan.points_read, scan.non_finite_dropped, len(scan.xyz_m)) == (300, 2, 298)


def test_the_digest_is_the_files_sha256(tmp_path, cloud):
    path = tmp_path / "scan.pcd"
    write_pcd(path, cloud, "binary")
    expected = hashlib.sha256(path.read_bytes()).hexdigest()
    assert read_points(path).sha256 == expected == file_sha256(path)


def test_an_empty_cloud_is_refused_naming_the_file(tmp_path):
    path = tmp_path / "empty.pcd"
    write_pcd(path, np.empty((0, 3)), "binary")
    with pytest.raises(TerrainError, match=r"empty\.pcd.*empty \(0 points\)"):
        read_points(path)


def test_an_all_nan_cloud_is_refused(tmp_path):
    path = tmp_path / "blind.pcd"
    write_pcd(path, np.full((50, 3), np.nan), "binary_compressed")
    with pytest.raises(TerrainError, match=r"blind\.pcd.*all 50 points are NaN"):
        read_points(path)


def test_fewer_than_three_finite_points_are_refused(tmp_path):
    path = tmp_path / "two.ply"
    write_ply(path, np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [np.nan, 0.0, 0.0]]))
    with pytest.raises(TerrainError, match=r"two\.ply.*only 2 finite point\(s\) of 3"):
        read_points(path)


def test_an_unknown_extension_names_the_supported_formats(tmp_path):
    path = tmp_path / "scan.xyz"
    path.write_text("0 0 0\n")
    with pytest.raises(TerrainError, match=r"scan\.xyz.*'\.xyz'.*\.pcd.*\.ply.*\.npy"):
        read_points(path)


def test_garbage_in_a_pcd_is_a_terrain_error_with_the_librarys_message(tmp_path):
    path = tmp_path / "garbage.pcd"
    path.write_bytes(np.random.default_rng(1).bytes(4096))
    with pytest.raises(TerrainError, match=r"garbage\.pcd: pypcd4 cannot read it as a PCD file \(\w+"):
        read_points(path)


def test_a_pcd_cut_short_is_refused(tmp_path, cloud):
    path = tmp_path / "cut.pcd"
    write_pcd(path, cloud, "binary", extra_fields=False)
    path.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(TerrainError, match=r"cut\.pcd"):
        read_points(path)
    write_pcd(path, cloud, "ascii", extra_fields=False)
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:-5]) + "\n")
    with pytest.raises(TerrainError, match=r"cut\.pcd: the header declares 300 points but the data holds 295"):
        read_points(path)


def test_a_cloud_without_z_is_refused_naming_its_fields(tmp_path):
    path = tmp_path / "flat.pcd"
    PointCloud.from_points([np.zeros(5), np.ones(5)], ("x", "y"), (np.float32, np.float32)).save(path)
    with pytest.raises(TerrainError, match=r"flat\.pcd: the PCD cloud has no z field \(fields: x y\)"):
        read_points(path)


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(TerrainError, match=r"nowhere\.ply: no such file"):
        read_points(tmp_path / "nowhere.ply")
