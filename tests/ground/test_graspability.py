"""Graspability of a height grid for HubRobo's spine gripper.

The compiled kernel gives every cell the score a plain voxel-by-voxel reference gives it (the terrain
as a 3-D boolean voxel array in the candidate's frame, the mask as its two 3-D boolean arrays, the
overlap counted with numpy), on random patches with holes and exact ties. Shapes whose answer is known
score as they should: a gripper-sized dome is graspable at its top; a plane, a pit, a spike thinner
than the palm, a knob smaller than the palm and a bulge too broad for the fingers are not; no mask
touching an unseen cell scores. Targets are the graspable clusters' centroids.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.ground.graspability import GraspMap, GraspTarget, graspable_targets, score_grid
from controller.ground.gripper import GripperGeometry, gripper_mask
from controller.terrain import TerrainError

V = 0.002  # the grid's resolution, HubRobo's voxel
HUBROBO = GripperGeometry()


# ------------------------------------------------------------------------------------- the reference

def reference_scores(z: np.ndarray, known: np.ndarray, resolution_m: float, gripper: GripperGeometry) -> np.ndarray:
    """The score's definition, voxel by voxel: for each known cell c, the mask's origin at its surface
    point; the terrain voxel at offset (di, dj), depth d_k is filled iff its centre z_c - d_k is at or
    below the surface there; score = (solid filled / solid) x (1 - clear filled / clear); 0 if the mask
    leaves the grid or any of its columns is an unknown cell."""
    mask = gripper_mask(gripper, resolution_m)
    solid, clear, depth = mask.solid, mask.clear, mask.depth_m
    footprint = (solid | clear).any(axis=2)
    r = mask.radius_cells
    nx, ny = z.shape
    out = np.zeros((nx, ny))
    for i in range(r, nx - r):
        for j in range(r, ny - r):
            window = (slice(i - r, i + r + 1), slice(j - r, j + r + 1))
            if not known[i, j] or not known[window][footprint].all():
                continue
            terrain = (z[i, j] - depth)[None, None, :] <= z[window][:, :, None]  # (n, n, layers) bool
            out[i, j] = (np.sum(terrain & solid) / np.sum(solid)) * (1.0 - np.sum(terrain & clear) / np.sum(clear))
    return out


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


# ----------------------------------------------------------------------------------------- terrains

def fbm(n: int, hurst: float, sigma_m: float, seed: int) -> np.ndarray:
    """A spectral fractional-Brownian height field, n x n, std sigma_m."""
    rng = np.random.default_rng(seed)
    k = np.hypot(np.fft.fftfreq(n)[:, None], np.fft.rfftfreq(n)[None, :])
    k[0, 0] = 1.0
    amp = k ** -(hurst + 1.0)
    amp[0, 0] = 0.0
    z = np.fft.irfft2(np.fft.rfft2(rng.standard_normal((n, n))) * amp, s=(n, n))
    return (z - z.mean()) * (sigma_m / z.std())


def radius_grid(n: int, centre: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x, y, r (metres) of an n x n grid at V centred on the origin, r from ``centre``."""
    c = (np.arange(n) - (n - 1) / 2.0) * V
    x, y = np.meshgrid(c, c, indexing="ij")
    return x, y, np.hypot(x - centre[0], y - centre[1])


def dome(r: np.ndarray, sphere_radius_m: float, height_m: float) -> np.ndarray:
    """A spherical cap of the given sphere radius, ``height_m`` tall, on the plane z = 0."""
    return np.maximum(np.sqrt(np.maximum(sphere_radius_m ** 2 - r ** 2, 0.0)) - (sphere_radius_m - height_m), 0.0)


def origin_of(n: int) -> tuple[float, float]:
    return (-(n - 1) / 2.0 * V, -(n - 1) / 2.0 * V)


def score(z: np.ndarray, known: np.ndarray | None = None, gripper: GripperGeometry = HUBROBO) -> GraspMap:
    known = np.ones(z.shape, dtype=bool) if known is None else known
    return score_grid(z, known, V, origin_of(z.shape[0]), gripper)


# ---------------------------------------------------------------------- the kernel is the definition

def _patches():
    rng = np.random.default_rng(7)
    n = 64
    _, _, r = radius_grid(n)
    with_domes = fbm(n, 0.8, 0.002, 3) + dome(r, 0.022, 0.02)
    yield "fractal H0.5", fbm(n, 0.5, 0.01, 1), None
    yield "fractal H0.3 with holes", fbm(n, 0.3, 0.008, 2), rng.random((n, n)) > 0.002
    smooth = np.cumsum(np.cumsum(rng.normal(size=(n, n)), axis=0), axis=1)
    yield "random smooth", (smooth - smooth.mean()) / smooth.std() * 0.01, None
    # heights on a 1 mm lattice: voxel centres fall exactly on surfaces, where rounding decides
    yield "ties", np.round(fbm(n, 0.5, 0.006, 4) / 0.001) * 0.001, None
    yield "dome on rough ground", with_domes, None
    holes = np.ones((n, n), dtype=bool)
    holes[10:13, 40:44] = False
    yield "dome with a hole nearby", with_domes, holes


@pytest.mark.parametrize("name, z, known", list(_patches()), ids=[p[0] for p in _patches()])
def test_the_kernel_gives_every_cell_the_voxel_references_score(name, z, known):
    known = np.ones(z.shape, dtype=bool) if known is None else known
    got = score(z, known)
    want = reference_scores(z, known, V, HUBROBO)
    assert got.scores.dtype == np.float32
    assert np.array_equal(got.scores, want.astype(np.float32)), name  # to the last bit of a float32
    for threshold in (0.9, 0.7, 0.5):
        assert iou(got.scores >= threshold, want.astype(np.float32) >= threshold) == 1.0


def test_another_gripper_and_voxel_too():
    limbero = GripperGeometry(palm_diameter_m=0.062, finger_joint_circle_m=0.069, finger_m=0.026, spine_m=0.025,
                              opening_deg=79.0, closing_deg=42.0, opening_spine_radius_m=0.077,
                              closing_height_m=0.027)
    n, res = 48, 0.004
    z = fbm(n, 0.6, 0.02, 5)
    known = np.ones((n, n), dtype=bool)
    got = score_grid(z, known, res, (0.0, 0.0), limbero)
    assert np.array_equal(got.scores, reference_scores(z, known, res, limbero).astype(np.float32))


# ------------------------------------------------------------------------------- known shapes

def test_a_dome_the_size_of_the_palm_is_graspable_at_its_top():
    n = 61
    _, _, r = radius_grid(n)
    z = dome(r, 0.020, 0.020)  # a hemisphere of radius 20 mm: taller than the closing height (16 mm)
    gm = score(z)
    top = (n // 2, n // 2)
    assert gm.scores[top] >= 0.9 and gm.scores[top] == gm.scores.max()
    ii, jj = np.nonzero(gm.graspable_mask)
    assert np.hypot(ii - top[0], jj - top[1]).max() <= 1.0  # the top and its neighbours, nowhere else
    assert gm.graspable(0.0, 0.0)
    (target,) = graspable_targets(gm)
    assert target.xyz_m == pytest.approx((0.0, 0.0, 0.020), abs=0.5e-3)
    assert target.score == pytest.approx(float(gm.scores[top])) and target.cells == len(ii)


def test_a_hold_the_closed_spines_fit_scores_full_marks():
    _, _, r = radius_grid(61)
    gm = score(dome(r, 0.025, 0.020))  # the cone to the closed tips fits inside it, the sweep is free
    assert gm.scores[30, 30] == 1.0


def test_a_plane_is_graspable_nowhere():
    gm = score(np.full((61, 61), 0.3))
    assert gm.scores.max() < 0.9
    assert not gm.graspable_mask.any() and graspable_targets(gm, min_height_m=-1.0) == []


def test_a_pit_is_not_graspable_at_its_bottom():
    _, _, r = radius_grid(61)
    z = np.where(r < 0.015, -0.02, 0.0)
    gm = score(z)
    assert gm.scores[30, 30] < 0.9 and not gm.graspable_mask.any()


def test_a_spike_thinner_than_the_palm_is_not_graspable():
    _, _, r = radius_grid(61)
    gm = score(np.where(r < 0.006, 0.04, 0.0))  # 12 mm wide, 40 mm tall
    assert gm.scores[30, 30] < 0.5  # the cone under the palm is mostly empty
    assert not gm.graspable_mask.any()


def test_a_knob_smaller_than_the_palm_and_a_bulge_too_broad_for_the_fingers_are_not_graspable():
    _, _, r = radius_grid(61)
    assert not score(dome(r, 0.010, 0.010)).graspable_mask.any()  # 20 mm across, the palm is 32
    assert not score(dome(r, 0.100, 0.020)).graspable_mask.any()  # the fingers cannot get round it


def test_unknown_cells_under_the_mask_give_zero():
    n = 61
    _, _, r = radius_grid(n)
    z = dome(r, 0.025, 0.020)
    known = np.ones((n, n), dtype=bool)
    known[40, 30] = False  # one unseen cell 20 mm from the top, under the mask
    gm = score(z, known)
    assert gm.scores[30, 30] == 0.0
    # every cell whose mask covers the hole scores 0, every other cell as if there were no hole
    mask = gripper_mask(HUBROBO, V)
    rr = mask.radius_cells
    covering = np.zeros((n, n), dtype=bool)
    covering[40 - rr:40 + rr + 1, 30 - rr:30 + rr + 1] = mask.footprint[::-1, ::-1]
    assert not gm.scores[covering].any()
    assert np.array_equal(gm.scores[~covering], score(z).scores[~covering])
    assert not gm.graspable_mask.any()  # the dome's graspable cells are all within reach of the hole
    known = np.ones((n, n), dtype=bool)
    known[30, 30] = False  # the candidate itself unseen
    assert score(z, known).scores[30, 30] == 0.0
    z_nan = z.copy()
    z_nan[0, 0] = np.nan  # an unseen cell's height is never read as rock: NaN there is fine
    known = np.ones((n, n), dtype=bool)
    known[0, 0] = False
    assert score(z_nan, known).scores[30, 30] == 1.0


def test_a_mask_that_leaves_the_grid_scores_zero():
    n = 61
    _, _, r = radius_grid(n)
    gm = score(dome(r, 0.025, 0.020))
    edge = gripper_mask(HUBROBO, V).radius_cells
    assert not gm.scores[:edge].any() and not gm.scores[-edge:].any()
    assert not gm.scores[:, :edge].any() and not gm.scores[:, -edge:].any()
    small = score(np.zeros((20, 20)))  # smaller than the mask: nothing scores, nothing fails
    assert not small.scores.any()


# ----------------------------------------------------------------------------------- the map

def _map(scores: np.ndarray, z: np.ndarray | None = None, threshold: float = 0.9) -> GraspMap:
    z = np.zeros(scores.shape) if z is None else z
    return GraspMap(scores=scores.astype(np.float32), z_m=z, known=np.ones(scores.shape, dtype=bool),
                    origin_m=(1.0, 2.0), resolution_m=V, gripper=HUBROBO, threshold=threshold)


def test_score_at_is_the_best_score_within_one_cell_of_the_point():
    s = np.zeros((10, 10))
    s[4, 4] = 0.95
    gm = _map(s)
    x4, y4 = 1.0 + 4 * V, 2.0 + 4 * V
    assert gm.score_at(x4, y4) == pytest.approx(0.95)
    assert gm.score_at(x4 + V, y4 - V) == pytest.approx(0.95)  # a diagonal neighbour: within one cell
    assert gm.score_at(x4 + 2 * V, y4) == 0.0
    xs = np.array([[x4, x4 + 0.4 * V], [x4 + 3 * V, np.nan]])
    got = gm.score_at(xs, y4)  # vectorised, broadcast, NaN scores 0
    assert got.shape == (2, 2) and np.allclose(got, [[0.95, 0.95], [0.0, 0.0]])
    assert gm.score_at(-50.0, 1e9) == 0.0  # off the grid
    assert gm.graspable(np.array([x4, x4 + 2 * V]), y4).tolist() == [True, False]
    assert gm.graspable_fraction == pytest.approx(1 / 100)


def test_targets_are_score_weighted_centroids_of_clusters_merged_within_32_mm():
    s = np.zeros((100, 100))
    s[10, 10], s[10, 11] = 0.9, 1.0  # one blob: the centroid leans to the better cell
    s[10, 25] = 0.95  # 28 mm from the blob: merged into it (single linkage within 32 mm)
    s[10, 40] = 0.92  # 30 mm from that one: merged too, through the chain
    s[80, 80] = 0.93  # far from all
    s[50, 50] = 0.5  # below the threshold: not a target
    z = np.full(s.shape, 0.01)
    z[80, 80] = -0.01  # below the regression plane
    gm = _map(s, z)
    merged, lone = graspable_targets(gm, min_height_m=-1.0)
    assert merged.cells == 4 and merged.score == pytest.approx(1.0)
    w = np.array([0.9, 1.0, 0.95, 0.92], dtype=np.float32).astype(float)
    cy = 2.0 + V * np.dot(w, [10, 11, 25, 40]) / w.sum()
    assert merged.xyz_m == pytest.approx((1.0 + 10 * V, cy, 0.01))
    assert lone.cells == 1 and lone.xyz_m == pytest.approx((1.0 + 80 * V, 2.0 + 80 * V, -0.01))
    assert isinstance(lone, GraspTarget)
    # the default keeps what stands above the plane z = 0; a tighter linkage splits the chain
    assert [t.cells for t in graspable_targets(gm)] == [4]
    assert sorted(t.cells for t in graspable_targets(gm, min_height_m=-1.0, cluster_m=0.029)) == [1, 1, 3]
    assert graspable_targets(_map(np.zeros((5, 5)))) == []


# ---------------------------------------------------------------------------------- bad input

def test_a_nan_height_in_a_seen_cell_is_refused():
    z = np.zeros((40, 40))
    z[3, 4] = np.nan
    with pytest.raises(TerrainError, match="non-finite"):
        score(z)


def test_a_known_grid_of_another_shape_is_refused():
    with pytest.raises(TerrainError, match="shape"):
        score_grid(np.zeros((40, 40)), np.ones((40, 39), dtype=bool), V, (0.0, 0.0))


@pytest.mark.parametrize("kwargs, match", [
    ({"z_m": np.zeros(40)}, "2-D"),
    ({"known": np.ones((40, 40))}, "boolean"),
    ({"resolution_m": 0.0}, "resolution_m"),
    ({"resolution_m": float("nan")}, "resolution_m"),
    ({"origin_m": (0.0, float("inf"))}, "origin_m"),
    ({"origin_m": (0.0,)}, "origin_m"),
    ({"threshold": 0.0}, "threshold"),
    ({"threshold": 1.5}, "threshold"),
    ({"gripper": "hubrobo"}, "GripperGeometry"),
    ({"resolution_m": 0.05}, "too coarse"),
])
def test_bad_input_is_a_terrain_error(kwargs, match):
    args = {"z_m": np.zeros((40, 40)), "known": np.ones((40, 40), dtype=bool), "resolution_m": V,
            "origin_m": (0.0, 0.0)}
    args.update(kwargs)
    with pytest.raises(TerrainError, match=match):
        score_grid(**args)


def test_the_map_keeps_its_own_read_only_copy_of_the_grid():
    z = np.zeros((40, 40))
    gm = score(z)
    z[0, 0] = 1.0
    assert gm.z_m[0, 0] == 0.0
    with pytest.raises(ValueError):
        gm.scores[0, 0] = 1.0
