"""The grasp-map cache: a second call loads what the first computed; another gripper, resolution,
threshold or key is another entry; a corrupt or foreign file is computed again, never an error."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controller.ground.graspability import GraspMap, cache_key, cached_grasp_map, default_cache_dir, score_grid
from controller.ground.gripper import GripperGeometry
from controller.terrain import TerrainError

V = 0.002


class Counting:
    """A compute callable that scores a small bumpy grid and counts its calls."""

    def __init__(self, gripper: GripperGeometry = GripperGeometry(), threshold: float = 0.9, resolution_m: float = V):
        self.calls = 0
        self.gripper, self.threshold, self.resolution_m = gripper, threshold, resolution_m

    def __call__(self) -> GraspMap:
        self.calls += 1
        n = 48
        c = (np.arange(n) - n / 2) * self.resolution_m
        x, y = np.meshgrid(c, c, indexing="ij")
        z = 0.02 * np.exp(-(x ** 2 + y ** 2) / 0.02 ** 2)
        known = np.ones((n, n), dtype=bool)
        known[0, :3] = False
        return score_grid(z, known, self.resolution_m, (0.5, -0.25), self.gripper, self.threshold)


def _same(a: GraspMap, b: GraspMap) -> bool:
    return (np.array_equal(a.scores, b.scores) and a.scores.dtype == b.scores.dtype
            and np.array_equal(a.z_m, b.z_m) and np.array_equal(a.known, b.known)
            and a.origin_m == b.origin_m and a.resolution_m == b.resolution_m and a.gripper == b.gripper
            and a.threshold == b.threshold and a.method == b.method)


def test_a_second_call_loads_instead_of_computing(tmp_path: Path):
    compute = Counting()
    first = cached_grasp_map("scan-a", compute, tmp_path)
    second = cached_grasp_map("scan-a", compute, tmp_path)
    assert compute.calls == 1
    assert _same(first, second)
    assert [p.suffix for p in tmp_path.iterdir()] == [".npz"]  # one whole file, no temporary left behind
    with pytest.raises(ValueError):
        second.scores[0, 0] = 1.0  # loaded maps are read-only like computed ones


def test_another_gripper_resolution_threshold_or_key_is_another_entry(tmp_path: Path):
    base = Counting()
    cached_grasp_map("scan-a", base, tmp_path)
    wider = GripperGeometry(palm_diameter_m=0.034)
    for key, compute, kwargs in [
        ("scan-a", Counting(gripper=wider), {"gripper": wider}),
        ("scan-a", Counting(threshold=0.8), {"threshold": 0.8}),
        ("scan-a", Counting(resolution_m=0.003), {"resolution_m": 0.003}),
        ("scan-b", Counting(), {}),
    ]:
        got = cached_grasp_map(key, compute, tmp_path, **kwargs)
        assert compute.calls == 1, (key, kwargs)
        assert got.gripper == compute.gripper and got.threshold == compute.threshold
    assert len(list(tmp_path.glob("*.npz"))) == 5
    cached_grasp_map("scan-a", base, tmp_path)
    assert base.calls == 1  # the first entry is still there
    assert cache_key("k", wider, V, 0.9) != cache_key("k", GripperGeometry(), V, 0.9)
    assert len(cache_key("k", wider, V, 0.9)) == 64


@pytest.mark.parametrize("damage", ["garbage", "truncated", "empty", "foreign"])
def test_a_corrupt_file_is_computed_again_never_an_error(tmp_path: Path, damage: str):
    compute = Counting()
    good = cached_grasp_map("scan-a", compute, tmp_path)
    (path,) = tmp_path.glob("*.npz")
    data = path.read_bytes()
    if damage == "garbage":
        path.write_bytes(b"not a zip file at all" * 10)
    elif damage == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "empty":
        path.write_bytes(b"")
    else:  # a whole .npz, but not one of ours
        with path.open("wb") as fh:
            np.savez(fh, scores=np.zeros((3, 3)))
    again = cached_grasp_map("scan-a", compute, tmp_path)
    assert compute.calls == 2 and _same(again, good)
    cached_grasp_map("scan-a", compute, tmp_path)
    assert compute.calls == 2  # rewritten whole: loads again


def test_the_default_directory_is_astroclimb_cache_or_the_users_cache(tmp_path: Path, monkeypatch):
    monkeypatch.setenv("ASTROCLIMB_CACHE", str(tmp_path / "c"))
    assert default_cache_dir() == tmp_path / "c"
    compute = Counting()
    cached_grasp_map("scan-a", compute)
    assert len(list((tmp_path / "c").glob("*.npz"))) == 1
    monkeypatch.delenv("ASTROCLIMB_CACHE")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_cache_dir() == tmp_path / "home" / ".cache" / "astroclimb" / "grasp"


def test_a_cache_that_cannot_be_written_still_gives_the_map(tmp_path: Path):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache directory should be")
    compute = Counting()
    assert isinstance(cached_grasp_map("scan-a", compute, blocker / "grasp"), GraspMap)
    assert compute.calls == 1


def test_a_compute_that_gives_another_grippers_map_is_refused(tmp_path: Path):
    with pytest.raises(TerrainError, match="another gripper"):
        cached_grasp_map("scan-a", Counting(gripper=GripperGeometry(palm_diameter_m=0.034)), tmp_path)
    with pytest.raises(TerrainError, match="GraspMap"):
        cached_grasp_map("scan-a", lambda: "not a map", tmp_path)  # type: ignore[arg-type, return-value]
    assert list(tmp_path.iterdir()) == []
