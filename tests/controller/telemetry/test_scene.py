"""The 3D view's geometry: the terrain mesh and the robot's joint transforms (pure numpy, no rerun calls)."""

from __future__ import annotations

import numpy as np

from controller.robot.describe import URDF_PATH
from controller.telemetry.scene import RobotPoser, terrain_mesh
from controller.terrain import HeightMap


def test_the_terrain_mesh_is_decimated_and_spans_the_map():
    rng = np.random.default_rng(1)
    hm = HeightMap.centred(rng.normal(0, 0.01, (257, 257)), 0.005)
    m = terrain_mesh(hm)
    assert len(m.triangles) <= 20_000 and m.stride > 1
    x0, x1, y0, y1 = hm.extent_m
    assert np.isclose(m.vertices_m[:, 0].min(), x0) and np.isclose(m.vertices_m[:, 0].max(), x1)
    assert np.isclose(m.vertices_m[:, 1].min(), y0) and np.isclose(m.vertices_m[:, 1].max(), y1)
    assert m.triangles.max() < len(m.vertices_m)
    assert np.allclose(m.vertices_m[:, 2], hm.height(m.vertices_m[:, 0], m.vertices_m[:, 1]))


def test_joint_transforms_match_rerun_s_own_urdf_kinematics(model):
    from rerun.urdf import UrdfTree

    poser = RobotPoser(URDF_PATH, tuple(model.joint_names))
    q = np.random.default_rng(2).uniform(-0.5, 0.5, (3, 12))
    trans, quats = poser.transforms(q)
    tree = UrdfTree.from_file_path(URDF_PATH)
    for f in range(3):
        for j, name in enumerate(model.joint_names):
            ref = tree.get_joint_by_name(name).compute_transform(q[f, j], clamp=False)
            ref_q = np.array(ref.quaternion.as_arrow_array().to_pylist()[0])
            ref_t = np.array(ref.translation.as_arrow_array().to_pylist()[0])
            assert abs(abs(ref_q @ quats[f * 12 + j]) - 1.0) < 1e-6
            assert np.allclose(ref_t, trans[f * 12 + j], atol=1e-6)
