"""The gripper's voxel mask: HubRobo's dimensions by default, checked when built; a SOLID cone where the
rock must be and a CLEAR finger sweep and palm clearance where it must not, disjoint, of the sizes the
module says, built voxel by voxel from the module docstring's inequalities; its columns say the same
as its voxels."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from controller.ground.gripper import GripperGeometry, gripper_mask
from controller.terrain import TerrainError

V = 0.002  # HubRobo's voxel, the grid's resolution


def test_the_defaults_are_hubrobos_dimensions_in_metres_and_degrees():
    g = GripperGeometry()
    assert (g.palm_diameter_m, g.finger_joint_circle_m, g.finger_m, g.spine_m, g.spine_depth_m) == \
        (0.032, 0.028, 0.015, 0.015, 0.005)
    assert (g.opening_deg, g.closing_deg, g.opening_spine_radius_m, g.closing_height_m) == (75.0, 30.0, 0.037, 0.016)
    assert (g.top_solid_margin_m, g.bottom_void_margin_m, g.palm_clearance_m) == (0.004, 0.002, 0.006)
    assert g.half_size_m == pytest.approx(0.014 + 0.015 + 0.0075)
    assert g.closed_tip_radius_m == pytest.approx(0.016 + 0.016 * math.tan(math.radians(30)))
    assert g.bite_radius_m == pytest.approx(g.closed_tip_radius_m - 0.002)
    assert g.open_tip_depth_m == pytest.approx((0.037 - 0.016) / math.tan(math.radians(75)))  # ~5.6 mm
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.palm_diameter_m = 0.05  # type: ignore[misc]


@pytest.mark.parametrize("field, value", [
    ("palm_diameter_m", 0.0), ("finger_m", -0.01), ("spine_m", float("nan")), ("closing_height_m", float("inf")),
    ("top_solid_margin_m", 0.0), ("palm_clearance_m", -0.001), ("spine_depth_m", "5 mm"), ("finger_m", True),
    ("opening_deg", 90.0), ("closing_deg", 0.0), ("closing_deg", -10.0), ("opening_deg", 120.0),
])
def test_a_bad_dimension_is_refused_naming_the_field(field, value):
    with pytest.raises(TerrainError, match=field):
        GripperGeometry(**{field: value})


def test_inconsistent_dimensions_are_refused():
    with pytest.raises(TerrainError, match="opening_deg"):
        GripperGeometry(opening_deg=30.0, closing_deg=40.0)  # opens less than it closes
    with pytest.raises(TerrainError, match="opening_spine_radius_m"):
        GripperGeometry(opening_spine_radius_m=0.018)  # the open fingers reach no further than the palm
    with pytest.raises(TerrainError, match="bottom_void_margin_m"):
        GripperGeometry(bottom_void_margin_m=0.03)  # nothing left to bite
    assert GripperGeometry(palm_clearance_m=0.0).palm_clearance_m == 0.0  # no palm clearance: allowed


def _mask_from_the_docstring(g: GripperGeometry, v: float) -> tuple[np.ndarray, np.ndarray]:
    """The mask written out voxel by voxel from the module docstring, plainly (no vectorisation)."""
    p, h = g.palm_radius_m, g.closing_height_m
    tan_c, tan_o = math.tan(math.radians(g.closing_deg)), math.tan(math.radians(g.opening_deg))
    ro, do, rc = g.opening_spine_radius_m, g.open_tip_depth_m, g.closed_tip_radius_m
    radius = int(math.floor(g.half_size_m / v + 1e-9))
    above, below = round(g.palm_clearance_m / v), round(h / v)
    n, layers = 2 * radius + 1, above + below
    solid = np.zeros((n, n, layers), dtype=bool)
    clear = np.zeros((n, n, layers), dtype=bool)
    tol = 1e-12
    for a in range(n):
        for b in range(n):
            r = math.hypot((a - radius) * v, (b - radius) * v)
            if r > g.half_size_m + tol:
                continue
            for layer in range(layers):
                d = (layer - above + 0.5) * v
                if d < 0:
                    clear[a, b, layer] = r <= p + tol  # the palm's clearance
                    continue
                if r <= g.bite_radius_m * d / h + tol:
                    solid[a, b, layer] = True  # the cone
                    continue
                # the sweep: outside the closed fingers + m_t, inside the opening cone, within R_o, and on
                # the palm's side of the chord from the open tip (ro, do) to the closed tip (rc, h)
                side = (r - ro) * (h - do) - (d - do) * (rc - ro)
                rim_side = (p - ro) * (h - do) - (0 - do) * (rc - ro)
                clear[a, b, layer] = (r > p + g.top_solid_margin_m + d * tan_c + tol and r <= p + d * tan_o + tol
                                      and r <= ro + tol and side * rim_side >= -tol)
    return solid, clear


@pytest.mark.parametrize("geom, voxel_m", [
    (GripperGeometry(), V),
    (GripperGeometry(), 0.003),
    (GripperGeometry(palm_clearance_m=0.0, closing_deg=20.0, opening_deg=80.0), V),
    (GripperGeometry(palm_diameter_m=0.062, finger_joint_circle_m=0.069, finger_m=0.026, spine_m=0.025,
                     opening_deg=79.0, closing_deg=42.0, opening_spine_radius_m=0.077, closing_height_m=0.027),
     0.004),  # LIMBERO's, at a coarser voxel
])
def test_the_mask_is_the_docstrings_geometry_voxel_for_voxel(geom, voxel_m):
    mask = gripper_mask(geom, voxel_m)
    solid, clear = _mask_from_the_docstring(geom, voxel_m)
    assert mask.solid.shape == solid.shape
    assert np.array_equal(mask.solid, solid)
    assert np.array_equal(mask.clear, clear)


def test_solid_and_clear_are_disjoint_and_sized_as_the_docstring_says():
    g = GripperGeometry()
    mask = gripper_mask(g, V)
    assert not np.any(mask.solid & mask.clear)
    # HubRobo at 2 mm: 18 cells either side, 8 layers below the origin (16 mm) and 3 above it (6 mm)
    assert mask.radius_cells == 18 and mask.layers == 8 and mask.top_layers == 3
    assert mask.height_m == pytest.approx(g.closing_height_m)
    assert (mask.n_solid, mask.n_clear) == (1128, 2503)
    assert mask.depth_m[0] == pytest.approx(-0.005) and mask.depth_m[-1] == pytest.approx(0.015)
    # the xy extent: every voxel within finger joint circle / 2 + finger + spine / 2, the farthest within
    # a voxel of it (the sweep's outer corner is thin)
    a, b, _ = np.nonzero(mask.solid | mask.clear)
    r = np.hypot(a - mask.radius_cells, b - mask.radius_cells) * V
    assert r.max() <= g.half_size_m and r.max() > g.half_size_m - V
    # the cone: the candidate's own column is solid all the way down; the widest layer is the deepest,
    # within the bite radius r_b, and no solid voxel is above the origin
    below = mask.solid[:, :, mask.top_layers:]
    assert below[mask.radius_cells, mask.radius_cells].all()
    widths = below.sum(axis=(0, 1))
    assert np.all(np.diff(widths) > 0)
    a, b = np.nonzero(below[:, :, -1])
    assert np.hypot(a - mask.radius_cells, b - mask.radius_cells).max() * V <= g.bite_radius_m
    assert not mask.solid[:, :, :mask.top_layers].any()
    # above the origin: exactly the palm's disk, every layer
    a, b = np.nonzero(mask.clear[:, :, 0])
    assert np.hypot(a - mask.radius_cells, b - mask.radius_cells).max() * V <= g.palm_radius_m
    assert np.array_equal(mask.clear[:, :, 0], mask.clear[:, :, mask.top_layers - 1])
    # the sweep starts outside the palm + margin and never reaches the closed tips' depth
    sweep = mask.clear[:, :, mask.top_layers:]
    a, b, _ = np.nonzero(sweep)
    assert np.hypot(a - mask.radius_cells, b - mask.radius_cells).min() * V > g.palm_radius_m + g.top_solid_margin_m
    assert not sweep[:, :, -1].any()


def test_the_columns_say_what_the_voxels_say():
    for geom in (GripperGeometry(), GripperGeometry(palm_clearance_m=0.0)):
        mask = gripper_mask(geom, V)
        n, top = mask.solid.shape[0], mask.top_layers
        solid = np.zeros_like(mask.solid)
        clear = np.zeros_like(mask.clear)
        for di, dj, s0, s1, c0, c1 in mask.columns:
            assert s0 <= s1 and c0 <= c1 and -top <= min(s0, c0) and max(s1, c1) <= mask.layers
            solid[di + mask.radius_cells, dj + mask.radius_cells, s0 + top:s1 + top] = True
            clear[di + mask.radius_cells, dj + mask.radius_cells, c0 + top:c1 + top] = True
        assert np.array_equal(solid, mask.solid) and np.array_equal(clear, mask.clear)
        # one row per column that holds a voxel, and none more
        assert len(mask.columns) == int(mask.footprint.sum())
        assert len({(int(r[0]), int(r[1])) for r in mask.columns}) == len(mask.columns)
        assert n == 2 * mask.radius_cells + 1
        # in metres: the spans of the runs
        x, y, (sd0, sd1), (cd0, cd1) = mask.column_intervals_m()[0]
        di, dj, s0, s1, c0, c1 = mask.columns[0]
        assert (x, y, sd0, sd1, cd0, cd1) == pytest.approx((di * V, dj * V, s0 * V, s1 * V, c0 * V, c1 * V))


def test_the_mask_is_read_only_and_built_once():
    mask = gripper_mask(GripperGeometry(), V)
    assert gripper_mask(GripperGeometry(), V) is mask
    for a in (mask.solid, mask.clear, mask.columns):
        with pytest.raises(ValueError):
            a[0] = 0


@pytest.mark.parametrize("voxel_m", [0.0, -0.002, float("nan"), "2 mm", None])
def test_a_bad_voxel_size_is_refused(voxel_m):
    with pytest.raises(TerrainError, match="voxel_m"):
        gripper_mask(GripperGeometry(), voxel_m)


def test_a_voxel_too_coarse_for_the_gripper_is_refused():
    with pytest.raises(TerrainError, match="too coarse"):
        gripper_mask(GripperGeometry(), 0.05)
