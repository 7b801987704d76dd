"""Inertia blocks and momentum: checked against the definitions (mass, CoM motion, momentum of the limbs)."""

import numpy as np
import pinocchio as pin


def test_base_block_carries_the_total_mass(model):
    dyn = model.dynamics(model.configuration(np.tile([0.2, 0.4, -1.4], 4)))
    np.testing.assert_allclose(dyn.H_b[:3, :3], model.total_mass_kg * np.eye(3), atol=1e-12)
    np.testing.assert_allclose(dyn.H_b, dyn.H_b.T, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(dyn.H_b) > 0)


def test_linear_momentum_is_mass_times_com_velocity(model):
    """H_b x_b + sum H_bm,i phi_i (linear rows) equals M * d(CoM)/dt, in the base frame."""
    rng = np.random.default_rng(3)
    pm = model.pinocchio_model
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    q = model.configuration(rng.uniform(model.lower_rad, model.upper_rad), rng.uniform(-1, 1, 3), quat)
    joint_rates = rng.normal(size=12)
    twist = rng.normal(size=6)
    v = model.velocity(joint_rates, twist)
    dyn = model.dynamics(q)
    momentum_base = dyn.H_b @ twist + sum(dyn.H_bm[i] @ joint_rates[3 * i:3 * i + 3] for i in range(4))
    eps = 1e-7
    com_rate = (model.com_in_world(pin.integrate(pm, q, eps * v)) - model.com_in_world(pin.integrate(pm, q, -eps * v))) / (2 * eps)
    R = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
    np.testing.assert_allclose(R @ momentum_base[:3], model.total_mass_kg * com_rate, atol=1e-6)
    # and the centroidal momentum agrees on the linear part
    np.testing.assert_allclose(model.centroidal_momentum(q, v)[:3], model.total_mass_kg * com_rate, atol=1e-6)


def test_angular_momentum_about_the_com_matches_the_centroidal_map(model):
    """Angular rows of H_b / H_bm are about the base origin; shifting to the CoM gives Pinocchio's h_G."""
    rng = np.random.default_rng(4)
    q = model.configuration(rng.uniform(model.lower_rad, model.upper_rad))
    v = model.velocity(rng.normal(size=12), rng.normal(size=6))
    dyn = model.dynamics(q)
    h = dyn.H_b @ v[:6] + sum(dyn.H_bm[i] @ model.joint_velocity_of(v)[3 * i:3 * i + 3] for i in range(4))
    lin, ang_base = h[:3], h[3:]
    ang_com = ang_base - np.cross(dyn.com_base_m, lin)
    np.testing.assert_allclose(model.centroidal_momentum(q, v)[3:], ang_com, atol=1e-9)


def test_coupling_block_is_the_swinging_limbs_momentum(model):
    """Moving one limb's joints with the base still: momentum = H_bm of that limb times its rates."""
    q = model.configuration(np.tile([0.0, 0.17, -1.83], 4))
    rates = np.zeros(12)
    rates[3:6] = [0.3, -0.5, 0.8]
    v = model.velocity(rates)
    dyn = model.dynamics(q)
    np.testing.assert_allclose(model.centroidal_momentum(q, v)[:3], dyn.H_bm[1][:3] @ rates[3:6], atol=1e-12)


def test_com_of_the_symmetric_stance_is_on_the_base_axis(model):
    q = model.configuration(model.ik(model.nominal_feet_base(0.14, 0.14, 0.11)))
    com = model.dynamics(q).com_base_m
    assert abs(com[0]) < 1e-12 and abs(com[1]) < 1e-12
    assert com[2] < 0  # the limbs hang below the base
