"""The robot's equations: kinematics, the reduced dynamics and their derivation."""

import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

from wmr_control.core import dynamics
from wmr_control.core.robot import (body_to_wheels, offset_pose, RobotParams, wheels_to_body,
                                    wrap_angle)
from wmr_control.errors import InvalidParameterError


def test_constraint_is_annihilated_by_velocity_map(rng):
    """S^T A^T = 0: every velocity the model allows satisfies the no-slip constraint."""
    for theta, offset in zip(rng.uniform(-4, 4, 20), rng.uniform(-0.2, 0.2, 20)):
        product = dynamics.velocity_map(theta, offset).T @ dynamics.constraint_matrix(
            theta, offset).T
        assert_allclose(product, np.zeros((2, 1)), atol=1e-15)


def test_reduced_matrices_are_projections_of_the_full_model(rng):
    """M-bar = S^T M S, V-bar = S^T M S_dot, B-bar = S^T B (eq. 38 from the full model)."""
    params = RobotParams(mass_kg=7.0, inertia_kg_m2=2.0, com_offset_m=0.08)
    for theta, w in zip(rng.uniform(-4, 4, 10), rng.uniform(-3, 3, 10)):
        s = dynamics.velocity_map(theta, params.com_offset_m)
        s_dot = dynamics.velocity_map_rate(theta, w, params.com_offset_m)
        full_m = dynamics.full_mass_matrix(params)
        assert_allclose(s.T @ full_m @ s, dynamics.mass_matrix(params), atol=1e-12)
        assert_allclose(s.T @ full_m @ s_dot, dynamics.coriolis_matrix(params, w), atol=1e-12)
        assert_allclose(s.T @ dynamics.full_input_matrix(params, theta),
                        dynamics.input_matrix(params), atol=1e-12)


def test_scalar_accelerations_match_the_matrix_form(rng):
    params = RobotParams(com_offset_m=0.1)
    for v, w, tau_r, tau_l in rng.uniform(-2, 2, (20, 4)):
        expected = np.linalg.solve(
            dynamics.mass_matrix(params),
            dynamics.input_matrix(params) @ [tau_r, tau_l]
            - dynamics.coriolis_matrix(params, w) @ [v, w])
        assert_allclose(dynamics.body_acceleration(params, v, w, tau_r, tau_l), expected,
                        rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize('v, w', [(0.3, 0.0), (0.0, 1.2), (-0.2, 0.7), (0.05, -2.0)])
def test_wheel_and_body_speeds_round_trip(v, w):
    params = RobotParams()
    right, left = body_to_wheels(params, v, w)
    assert_allclose(wheels_to_body(params, right, left), (v, w), atol=1e-14)


def test_wheel_speeds_follow_eqs_5_and_6():
    params = RobotParams(wheel_radius_m=0.05, half_track_m=0.5)
    assert_allclose(wheels_to_body(params, 10.0, 6.0), (0.4, 0.2))


def test_centre_of_mass_lies_ahead_of_the_axle():
    pose_p = (1.0, 2.0, math.pi / 2)
    pose_c = offset_pose(pose_p, 0.05)
    assert_allclose(pose_c, (1.0, 2.05, math.pi / 2), atol=1e-15)
    assert_allclose(offset_pose(pose_c, -0.05), pose_p, atol=1e-15)


@pytest.mark.parametrize('angle, wrapped', [(3 * math.pi, math.pi), (-math.pi, math.pi),
                                            (2 * math.pi + 0.1, 0.1), (-0.5, -0.5)])
def test_wrap_angle(angle, wrapped):
    assert wrap_angle(angle) == pytest.approx(wrapped)


@pytest.mark.parametrize('field, value', [('mass_kg', -1.0), ('wheel_radius_m', 0.0),
                                          ('inertia_kg_m2', math.nan),
                                          ('half_track_m', math.inf),
                                          ('viscous_friction_N_m_s', -0.1),
                                          ('com_offset_m', 'far')])
def test_invalid_robot_parameters_name_the_field(field, value):
    with pytest.raises(InvalidParameterError, match=f'RobotParams.{field}'):
        RobotParams(**{field: value})
