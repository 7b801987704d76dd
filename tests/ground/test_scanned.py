"""The ground from a scan file, end to end: a tilted synthetic scan of a known fractal comes back as that
fractal, its provenance traces the exact file, a .npy height map loads as `run --terrain` loads it, and
either can be gridded again at another resolution."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from controller.ground.scanned import load_ground
from controller.terrain import HeightMap, TerrainError
from sim.fractal import fractal_heightmap
from sim.scan_synth import scan_to_world, synthetic_scan, write_pcd

SENSOR_M, TILT_DEG = (0.0, -0.6, 0.5), 60.0
NAN_POINTS = 20


@pytest.fixture(scope="module")
def truth() -> HeightMap:
    return fractal_heightmap(size_m=0.64, resolution_m=0.005, sigma_m=0.01, hurst=0.8, seed=3)


@pytest.fixture(scope="module")
def scan_file(tmp_path_factory, truth):
    """A board of fractal ground tilted 60 deg before a sensor: 0.5 mm range noise, 3 % dropout in
    three blobs, 5 far outliers, 20 NaN points, as a binary_compressed PCD with extra fields."""
    xyz = synthetic_scan(truth, SENSOR_M, TILT_DEG, noise_m=0.0005, hole_fraction=0.03, seed=1,
                         spacing_m=0.004, outliers=5)
    path = tmp_path_factory.mktemp("scan") / "board.pcd"
    write_pcd(path, xyz, "binary_compressed", extra_fields=True, nan_points=NAN_POINTS, seed=2)
    return path, len(xyz)


@pytest.fixture(scope="module")
def ground(scan_file):
    return load_ground(scan_file[0], resolution_m=0.005)


def _cells(hm: HeightMap) -> np.ndarray:
    nx, ny = hm.z_m.shape
    gx, gy = np.meshgrid(hm.origin_m[0] + hm.resolution_m * np.arange(nx),
                         hm.origin_m[1] + hm.resolution_m * np.arange(ny), indexing="ij")
    return np.stack([gx, gy, hm.z_m], axis=-1)


def test_a_tilted_scan_comes_back_as_the_ground_it_was_taken_of(ground, truth):
    assert ground.frame.normal_tilt_deg == pytest.approx(TILT_DEG, abs=1.0)
    seen = _cells(ground.height_map)[ground.known]
    # each seen cell: terrain frame -> the scan's (input) frame -> the fractal's frame, against the fractal
    world = scan_to_world(ground.frame.to_input(seen), SENSOR_M, TILT_DEG)
    error = world[:, 2] - truth.height(world[:, 0], world[:, 1])
    assert len(seen) > 0.9 * 128 * 128
    assert np.sqrt(np.mean(error ** 2)) < 0.002  # a few mm RMS, from 0.5 mm noise
    assert np.percentile(np.abs(error), 99) < 0.003


def test_provenance_traces_the_file_and_counts_what_was_lost(ground, scan_file):
    path, points = scan_file
    p = ground.provenance
    assert p.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert (p.path, p.format) == (str(path), "pcd-binary_compressed")
    assert (p.points_read, p.non_finite_dropped) == (points + NAN_POINTS, NAN_POINTS)
    assert p.outliers_removed >= 5  # the far ones at least
    assert len(ground.points_terrain_m) == points - p.outliers_removed
    assert p.hole_cells > 0 and p.hole_fraction == pytest.approx(p.hole_cells / ground.known.size)
    assert p.hole_cells == np.count_nonzero(~ground.known)
    assert p.extent_m == ground.height_map.extent_m and p.resolution_m == 0.005
    assert set(ground.stages_s) == {"read_s", "frame_s", "outliers_s", "grid_s"}
    assert all(v >= 0.0 for v in ground.stages_s.values())


def test_the_summary_is_json(ground):
    s = json.loads(json.dumps(ground.summary()))
    assert s["provenance"]["format"] == "pcd-binary_compressed"
    assert s["frame"]["normal_tilt_deg"] == pytest.approx(ground.frame.normal_tilt_deg)
    assert len(s["frame"]["rotation_rows"]) == 3


def test_holes_are_filled_no_higher_than_what_was_seen_next_to_them(ground):
    z, known = ground.height_map.z_m, ground.known
    padded_z = np.pad(np.where(known, z, np.inf), 1, constant_values=np.inf)
    nx, ny = z.shape
    lowest_seen_neighbour = np.min([padded_z[1 + di:1 + di + nx, 1 + dj:1 + dj + ny]
                                    for di in (-1, 0, 1) for dj in (-1, 0, 1)], axis=0)
    edge = ~known & np.isfinite(lowest_seen_neighbour)  # hole cells next to a seen cell
    assert edge.any()
    assert np.all(z[edge] <= lowest_seen_neighbour[edge])


def test_a_scan_grids_again_finer_from_its_points(ground):
    fine = ground.regrid(0.002)
    assert fine.resolution_m == 0.002
    coarse_x = ground.height_map.extent_m
    assert fine.origin_m == pytest.approx((coarse_x[0], coarse_x[2]))
    # where both saw the ground they agree
    pts = _cells(fine.height_map())[fine.known]
    i = np.rint((pts[:, 0] - coarse_x[0]) / 0.005).astype(int)
    j = np.rint((pts[:, 1] - coarse_x[2]) / 0.005).astype(int)
    both = ground.known[i.clip(0, ground.known.shape[0] - 1), j.clip(0, ground.known.shape[1] - 1)]
    diff = pts[both, 2] - ground.height_map.height(pts[both, 0], pts[both, 1])
    assert np.sqrt(np.mean(diff ** 2)) < 0.001


def test_a_npy_height_map_loads_as_run_terrain_loads_it(tmp_path, truth):
    path = tmp_path / "map.npy"
    placed = HeightMap(truth.z_m, truth.resolution_m, (0.1, -0.2))
    placed.save(path)  # with its .npy.json placement
    g = load_ground(path, resolution_m=0.01)  # the file's own resolution wins
    expected = HeightMap.load(path)
    np.testing.assert_array_equal(g.height_map.z_m, expected.z_m)
    assert (g.height_map.resolution_m, g.height_map.origin_m) == (expected.resolution_m, expected.origin_m)
    assert g.known.all() and g.provenance.hole_cells == 0 and g.provenance.format == "npy"
    np.testing.assert_array_equal(g.frame.rotation, np.eye(3))
    assert g.provenance.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()


def test_a_bare_npy_is_centred_and_its_nan_cells_are_holes(tmp_path):
    z = np.tile(np.linspace(0.0, 0.04, 9), (9, 1)).T.copy()  # rises along x
    z[4:6, 4:6] = np.nan
    path = tmp_path / "bare.npy"
    np.save(path, z)
    g = load_ground(path, resolution_m=0.02)
    assert g.height_map.origin_m == pytest.approx((-0.08, -0.08))  # HeightMap.centred's placement
    np.testing.assert_array_equal(g.known, np.isfinite(z))
    assert g.provenance.hole_cells == 4 and g.provenance.non_finite_dropped == 4
    rim = np.array([z[i, j] for i in range(3, 7) for j in range(3, 7) if np.isfinite(z[i, j])])
    assert np.all(g.height_map.z_m[4:6, 4:6] == rim.min())


def test_a_npy_map_regrids_bilinearly_with_the_nearest_known_mask(tmp_path):
    z = np.add.outer(np.linspace(0.0, 0.08, 9), np.linspace(0.0, 0.04, 9))  # a plane: bilinear is exact
    z[0, 0] = np.nan
    path = tmp_path / "plane.npy"
    np.save(path, z)
    g = load_ground(path, resolution_m=0.01)
    fine = g.regrid(0.005)
    assert fine.z_m.shape == (17, 17) and fine.origin_m == pytest.approx((-0.04, -0.04))
    np.testing.assert_allclose(fine.z_m[2:, 2:], g.height_map.height(*_cells(fine.height_map())[2:, 2:, :2]
                                                                      .transpose(2, 0, 1)), atol=1e-15)
    np.testing.assert_allclose(fine.z_m[::2, ::2][1:, 1:], z[1:, 1:], atol=1e-15)
    np.testing.assert_array_equal(fine.known[::2, ::2], np.isfinite(z))  # nearest: the source cell's own
    assert not fine.known[0, 0] and fine.known[2, 2]


def test_bad_files_are_terrain_errors_naming_them(tmp_path):
    with pytest.raises(TerrainError, match=r"ground\.las.*\.pcd.*\.ply.*\.npy"):
        load_ground(tmp_path / "ground.las")
    np.save(tmp_path / "line.npy", np.zeros(5))
    with pytest.raises(TerrainError, match=r"line\.npy: a height map must be a 2-D grid"):
        load_ground(tmp_path / "line.npy")
    np.save(tmp_path / "blind.npy", np.full((4, 4), np.nan))
    with pytest.raises(TerrainError, match=r"blind\.npy: only 0 of 16 cells are finite"):
        load_ground(tmp_path / "blind.npy")
    with pytest.raises(TerrainError, match="resolution must be > 0"):
        load_ground(tmp_path / "blind.npy", resolution_m=-1.0)
