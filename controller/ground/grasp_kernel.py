"""The compiled graspability kernel: a gripper mask's score at every cell of a height grid.

The definition (what the brute-force reference of the tests computes voxel by voxel): the mask of
:mod:`controller.ground.gripper` is placed with its origin at the cell's surface point (x_c, y_c, h_c);
its voxel at column offset (di, dj), layer k has its centre at height h_c - (k + 1/2) v, and is filled
by the rock iff that centre is at or below the surface there::

    filled(k) = h_c - (k + 0.5) * v <= z[i + di, j + dj]        (float64, exactly this expression)

solid = the mask's SOLID voxels filled, clear = its CLEAR voxels filled, and

    score = (solid / n_solid) * (1 - clear / n_clear)            in [0, 1]

0 where the cell is unknown, where any column of the mask falls on an unknown cell, or where the mask
leaves the grid.

How it is counted. ``filled(k)`` is monotone in k (the centre only gets lower), so in one column the
filled voxels are the layers k >= k*, k* the first filled layer, and a run [k0, k1) of the mask has
k1 - clamp(k*, k0, k1) of them filled. k* is ceil((h_c - z) / v - 1/2), corrected by one layer where
the float expression above disagrees with that estimate (at a tie, to the last bit): the counts are
those of the voxel definition exactly, with one column look-up per mask column instead of one per voxel.

Loop order: rows in parallel; within a row, for each mask column, a pass along the row (contiguous
heights, branch-free, so it vectorises; the accumulators are rows of the caller's work array: no
allocation in the loops), and a second pass counting unknown cells only when the grid has any; then
the row's scores. No approximation and no early exit: every cell gets its full score.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(parallel=True, cache=True)
def grasp_scores(z, unknown, columns, k_lo, k_hi, n_solid, n_clear, voxel_m, radius, out, work):  # pragma: no cover
    """Fill ``out`` (nx, ny) float32 with every cell's score; returns it.

    z (nx, ny) float64 heights (finite everywhere: an unknown cell's height is never read as rock, but
    it is read); unknown (nx, ny) uint8, 1 where the sensor did not see the cell; columns (n, 6) int32
    rows (di, dj, solid_k0, solid_k1, clear_k0, clear_k1) as
    :attr:`controller.ground.gripper.GripperMask.columns`; [k_lo, k_hi) the mask's layers (k_lo = -A
    <= 0, k_hi = K); n_solid, n_clear its voxel counts; radius its half size in cells (no column
    further than that); work
    (3, nx, ny) float64, overwritten (the per-cell counts: whole numbers, exact in float64).
    """
    nx, ny = z.shape
    ncol = columns.shape[0]
    inv_v = 1.0 / voxel_m
    q_lo = float(k_lo) - 1.0
    q_hi = float(k_hi) + 1.0
    any_unknown = False
    for i in range(nx):
        for j in range(ny):
            if unknown[i, j] != 0:
                any_unknown = True
    for i in prange(nx):
        orow = out[i]
        for j in range(ny):
            orow[j] = 0.0
        if i < radius or i >= nx - radius or ny <= 2 * radius:
            continue  # the mask would leave the grid
        j0 = radius
        n = ny - 2 * radius
        zc = z[i, j0:j0 + n]
        uc = unknown[i, j0:j0 + n]
        acc_s = work[0, i, :n]
        acc_c = work[1, i, :n]
        acc_b = work[2, i, :n]
        for j in range(n):
            acc_s[j] = 0.0
            acc_c[j] = 0.0
            acc_b[j] = 0.0
        for c in range(ncol):
            di = columns[c, 0]
            dj = columns[c, 1]
            s0 = float(columns[c, 2])
            s1 = float(columns[c, 3])
            c0 = float(columns[c, 4])
            c1 = float(columns[c, 5])
            zn = z[i + di, j0 + dj:j0 + dj + n]
            for j in range(n):  # branch-free and in floats (np.ceil, not math.ceil's int), so it vectorises
                hc = zc[j]
                h = zn[j]
                q = min(max((hc - h) * inv_v - 0.5, q_lo), q_hi)  # clamped: a far surface fills all or none
                k = np.ceil(q)  # the first filled layer, to within one
                lower = hc - (k - 0.5) * voxel_m <= h  # layer k - 1 is filled after all
                at_k = hc - (k + 0.5) * voxel_m <= h
                k = k - 1.0 if lower else (k if at_k else k + 1.0)
                acc_s[j] += s1 - min(max(k, s0), s1)
                acc_c[j] += c1 - min(max(k, c0), c1)
            if any_unknown:  # a separate pass, only when the grid has holes
                un = unknown[i + di, j0 + dj:j0 + dj + n]
                for j in range(n):
                    acc_b[j] += un[j]
        for j in range(n):
            if acc_b[j] == 0.0 and uc[j] == 0:
                orow[j0 + j] = (acc_s[j] / n_solid) * (1.0 - acc_c[j] / n_clear)
    return out


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernel on tiny inputs, so the first real map does not
    pay for it."""
    from controller.ground.gripper import GripperGeometry, gripper_mask

    mask = gripper_mask(GripperGeometry(), 0.008)
    n = 2 * mask.radius_cells + 3
    z = np.zeros((n, n))
    unknown = np.zeros((n, n), dtype=np.uint8)
    out = np.empty((n, n), dtype=np.float32)
    work = np.empty((3, n, n), dtype=np.float64)
    grasp_scores(z, unknown, np.ascontiguousarray(mask.columns), -mask.top_layers, mask.layers, mask.n_solid,
                 mask.n_clear, mask.voxel_m, mask.radius_cells, out, work)
