"""The hold check's draw, one control cycle, compiled (numba).

:class:`controller.runtime.grip.HoldCheck` says what the check judges and why; this is its per-cycle
arithmetic over the checked feet: each foot's resistance against its draw (force along the draw, less
its baseline), the lag of the foot behind its command (by the encoders, through the Jacobian), the
windows of samples in a row that make a verdict, the stiffness sums, and the draw's advance. Written
as Python over numpy scalars it was ~45 us of a 2 ms cycle while a check ran (which is through every
swing); compiled it is a few.

The per-foot state lives in three arrays the caller owns (nothing allocates here):

- ``fs`` (n, FS_COLS) floats: the draw's progress ``W`` (0..1 of its length), the baseline's mean, M2
  and count (Welford), the best resistance, how far the foot followed, and the four least-squares sums
  of (drawn, resisted);
- ``ic`` (n, IC_COLS) ints: the held and loose windows' runs, the samples judged;
- ``flags`` (n, FLAG_COLS) bools: usable (a draw this foot can make), passed (held), loose.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from controller.planning.geometry import quintic_blend

# fs columns
W, MEAN, M2, NSET, BEST, FOLLOW, SX, SXX, SY, SXY = range(10)
FS_COLS = 10
# ic columns
HELD_RUN, LOOSE_RUN, SAMPLES = range(3)
IC_COLS = 3
# flags columns
USABLE, PASSED, LOOSE = range(3)
FLAG_COLS = 3
# params, in this order
P_FULL_M, P_MIN_N, P_NOISE_K, P_STIFF_N_M, P_FOLLOW_FRACTION, P_WINDOW = range(6)

_quintic = njit(cache=True)(quintic_blend)  # the planners' blend, compiled for the kernels here


@njit(cache=True)
def threshold_n(fs, k, min_n, noise_k):  # pragma: no cover
    """Foot ``k``'s force threshold: the floor, or noise_k x its settle's noise, the larger."""
    n = fs[k, NSET]
    noise = math.sqrt(fs[k, M2] / (n - 1.0)) if n > 1.0 else 0.0
    return max(min_n, noise_k * noise)


@njit(cache=True)
def stiffness(fs, ic, k):  # pragma: no cover
    """Foot ``k``'s least-squares slope of resisted against drawn (N/m); NaN before two distinct draws."""
    n = float(ic[k, SAMPLES])
    sx, sxx, sy, sxy = fs[k, SX], fs[k, SXX], fs[k, SY], fs[k, SXY]
    den = n * sxx - sx * sx
    if n >= 2.0 and den > 1e-18:
        return (n * sxy - sx * sy) / den
    return math.nan


@njit(cache=True)
def _blend(x):  # pragma: no cover
    """The quintic blend of ``x`` clipped to [0, 1]: no velocity or acceleration step at either end."""
    return _quintic(min(max(x, 0.0), 1.0))


@njit(cache=True)
def draw_step(limbs, fs, ic, flags, u, force, fresh, has_fresh, jac, commanded, joints, q0, track, dw, params):  # pragma: no cover
    """Judge this cycle's samples of every checked foot and advance the draws that go on.

    limbs (n,) the checked feet's limb indices; u (n, 3) each draw's direction (base frame); force
    (L, 3) the feet's forces; fresh (3L,) bools, used when ``has_fresh``; jac (L, 3, 3); commanded,
    joints, q0 (3L,) the joints commanded, measured, and commanded minus measured as the draw began,
    used when ``track``; dw the draw's advance this cycle (of its length).
    Returns True when every foot is judged or drawn the whole way (the verdict)."""
    full = params[P_FULL_M]
    min_n, noise_k = params[P_MIN_N], params[P_NOISE_K]
    stiff_thr, follow_frac = params[P_STIFF_N_M], params[P_FOLLOW_FRACTION]
    window = int(params[P_WINDOW])
    n = limbs.shape[0]
    for k in range(n):
        if not flags[k, USABLE] or flags[k, PASSED] or flags[k, LOOSE]:
            continue
        i = limbs[k]
        j0 = 3 * i
        advance = True
        if has_fresh and not (fresh[j0] and fresh[j0 + 1] and fresh[j0 + 2]):
            pass  # a stale reading is no evidence: the draw goes on
        else:
            resisted = force[i, 0] * u[k, 0] + force[i, 1] * u[k, 1] + force[i, 2] * u[k, 2] - fs[k, MEAN]
            if math.isfinite(resisted):
                ic[k, SAMPLES] += 1
                if resisted > fs[k, BEST]:
                    fs[k, BEST] = resisted
                thr = threshold_n(fs, k, min_n, noise_k)
                followed = math.nan
                drawn = _blend(fs[k, W]) * full
                if track:
                    lag = 0.0
                    for r in range(3):
                        d = 0.0
                        for c in range(3):
                            d += jac[i, r, c] * (commanded[j0 + c] - joints[j0 + c] - q0[j0 + c])
                        lag += u[k, r] * d
                    followed = drawn - lag
                    if math.isfinite(followed):
                        fs[k, FOLLOW] = followed
                fs[k, SX] += drawn
                fs[k, SXX] += drawn * drawn
                fs[k, SY] += resisted
                fs[k, SXY] += drawn * resisted
                ic[k, HELD_RUN] = ic[k, HELD_RUN] + 1 if resisted >= thr else 0
                s = stiffness(fs, ic, k)
                springy = s >= stiff_thr  # (NaN: not yet)
                moved = math.isfinite(followed) and followed >= follow_frac * full and not springy
                ic[k, LOOSE_RUN] = ic[k, LOOSE_RUN] + 1 if moved and resisted < thr else 0
                if ic[k, HELD_RUN] >= window:
                    flags[k, PASSED] = True
                    advance = False
                elif ic[k, LOOSE_RUN] >= window:
                    flags[k, LOOSE] = True
                    advance = False
        if advance:
            fs[k, W] = min(fs[k, W] + dw, 1.0)
    for k in range(n):
        if flags[k, USABLE] and not flags[k, PASSED] and not flags[k, LOOSE] and fs[k, W] < 1.0:
            return False
    return True


@njit(cache=True)
def settle_step(limbs, fs, u, force):  # pragma: no cover
    """One settle sample of each checked foot's force along its draw (Welford: mean and spread)."""
    for k in range(limbs.shape[0]):
        i = limbs[k]
        x = force[i, 0] * u[k, 0] + force[i, 1] * u[k, 1] + force[i, 2] * u[k, 2]
        if not math.isfinite(x):
            continue
        fs[k, NSET] += 1.0
        d = x - fs[k, MEAN]
        fs[k, MEAN] += d / fs[k, NSET]
        fs[k, M2] += d * (x - fs[k, MEAN])


@njit(cache=True)
def release_step(fs, dw):  # pragma: no cover
    """Let every draw go, twice as fast as it grew; True while any is still out."""
    out = False
    for k in range(fs.shape[0]):
        fs[k, W] = max(fs[k, W] - 2.0 * dw, 0.0)
        if fs[k, W] > 0.0:
            out = True
    return out


@njit(cache=True)
def offsets(limbs, fs, dq, offset):  # pragma: no cover
    """Each checked limb's joint offset s(w) dq (s the quintic blend: no velocity step as a draw starts)."""
    for k in range(limbs.shape[0]):
        i = limbs[k]
        s0 = _blend(fs[k, W])
        for c in range(3):
            offset[3 * i + c] = s0 * dq[3 * i + c]


def warm_up() -> None:
    """Load (or compile) the kernels now, so the first check in the loop does not pay for it."""
    limbs = np.array([0, 1], dtype=np.int64)
    fs = np.zeros((2, FS_COLS))
    ic = np.zeros((2, IC_COLS), dtype=np.int64)
    flags = np.ones((2, FLAG_COLS), dtype=np.bool_)
    flags[:, PASSED] = flags[:, LOOSE] = False
    q = np.zeros(12)
    params = np.array([0.001, 0.04, 4.0, 100.0, 0.7, 10.0])
    draw_step(limbs, fs, ic, flags, np.zeros((2, 3)), np.zeros((4, 3)), np.ones(12, dtype=np.bool_), True,
              np.zeros((4, 3, 3)), q, q, q, True, 0.01, params)
    release_step(fs, 0.01)
    settle_step(limbs, fs, np.zeros((2, 3)), np.zeros((4, 3)))
    threshold_n(fs, 0, 0.04, 4.0)
    stiffness(fs, ic, 0)
    offsets(limbs, fs, q, q.copy())
