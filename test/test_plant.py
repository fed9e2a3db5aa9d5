"""The simulated robot: integration accuracy, motors, encoders, noise."""

import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

from wmr_control.core.motor import MotorParams
from wmr_control.core.odometry import encoder_covariances, EncoderOdometry
from wmr_control.core.robot import RobotParams
from wmr_sim.plant import derivative, EncoderParams, Plant, PlantParams, TrueGeometry


def test_full_duty_reaches_the_no_load_speed():
    plant = Plant()
    for _ in range(300):
        plant.step(0.01, 1.0, 1.0)
    wheel_speed = MotorParams().no_load_speed_rad_s
    assert plant.wheel_speeds_rad_s == pytest.approx((wheel_speed, wheel_speed), rel=1e-6)
    assert plant.body_velocity[0] == pytest.approx(wheel_speed * 0.05, rel=1e-6)


def test_rk4_matches_a_fine_reference_to_fourth_order():
    """Halving the sub-step cuts the error about 16x, and steps agree with derivative()."""
    def final_pose(substep):
        plant = Plant(PlantParams(RobotParams(com_offset_m=0.1)), max_substep_s=substep)
        for k in range(200):
            plant.step(0.01, 0.6 + 0.3 * math.sin(k / 20), 0.2)
        return np.array(plant.x)
    reference = final_pose(1e-4)
    coarse = np.abs(final_pose(1e-2) - reference).max()
    fine = np.abs(final_pose(5e-3) - reference).max()
    assert 10 < coarse / fine < 20
    # One Euler step of derivative() from the same state agrees with a tiny RK4 step.
    params = PlantParams()
    plant = Plant(params, (0.0, 0.0, 0.3))
    plant.step(0.1, 0.5, -0.2)
    x0 = np.array(plant.x)
    plant.step(1e-6, 0.5, -0.2)
    assert_allclose((np.array(plant.x) - x0) / 1e-6,
                    derivative(0.0, x0, [0.5, -0.2], params), rtol=1e-4, atol=1e-6)


def test_encoders_quantise_and_odometry_follows_the_robot():
    encoder = EncoderParams(counts_per_rev=3200)
    plant = Plant(encoder=encoder, start_pose_p=(0.5, -0.5, 1.0))
    odometry = EncoderOdometry(RobotParams(), encoder.counts_per_rev, plant.pose_p)
    odometry.reset(plant.pose_p, plant.encoder_ticks())
    for k in range(1000):
        plant.step(0.01, 0.4, 0.3 + 0.1 * math.sin(k / 50))
        odometry.update(plant.encoder_ticks(), 0.01)
    ticks = plant.encoder_ticks()
    assert all(isinstance(count, int) for count in ticks)
    assert_allclose(odometry.pose[:2], plant.pose_p[:2], atol=0.01)
    assert odometry.pose[2] == pytest.approx(plant.pose_p[2], abs=0.01)


# A 0.5 % wheel diameter mismatch and a 2 % track error (issue 21's hidden robot).
TRUE_WHEELS = TrueGeometry(right_wheel_radius_m=0.05 * 1.0025, left_wheel_radius_m=0.05 * 0.9975,
                           half_track_m=0.5 * 1.02)


@pytest.mark.parametrize('duties', [(0.5, 0.5), (0.4, -0.4), (0.6, 0.3)],
                         ids=['straight', 'turn in place', 'arc'])
def test_the_robot_moves_on_its_true_wheels_and_the_nominal_odometry_drifts(duties):
    robot = RobotParams()
    plant = Plant(PlantParams(robot, truth=TRUE_WHEELS))
    odometry = EncoderOdometry(robot, plant.encoder.counts_per_rev)
    odometry.reset(plant.pose_p, plant.encoder_ticks())
    for _ in range(300):
        plant.step(0.01, *duties)
        odometry.update(plant.encoder_ticks(), 0.01)
    right, left = plant.wheel_angles_rad
    # The body moved as its true wheels rolled: heading and path length from their angles.
    r_right, r_left, half_track = TRUE_WHEELS.of(robot)
    assert plant.x[2] == pytest.approx((r_right * right - r_left * left) / (2 * half_track),
                                       abs=1e-12)
    assert plant.x[5] == pytest.approx((r_right * right + r_left * left) / 2, abs=1e-12)
    speeds = plant.wheel_speeds_rad_s
    assert plant.body_velocity == pytest.approx(
        ((r_right * speeds[0] + r_left * speeds[1]) / 2,
         (r_right * speeds[0] - r_left * speeds[1]) / (2 * half_track)), abs=1e-12)
    # The odometry counted the same wheels with the nominal geometry, so it turned by
    # r (phi_r - phi_l) / 2L (to a count), not by what the robot did.
    count = 2 * math.pi / plant.encoder.counts_per_rev
    nominal = robot.wheel_radius_m * (right - left) / (2 * robot.half_track_m)
    assert odometry.pose[2] == pytest.approx(nominal, abs=2 * count * 0.05 / 0.5)
    assert abs(odometry.pose[2] - plant.pose_p[2]) > 0.004       # 0.23 degrees or more


def test_nominal_true_wheels_are_the_nominal_robot_to_the_bit(rng):
    """TrueGeometry() (all 0) is the robot's own wheels: the plant is unchanged."""
    robot = RobotParams(wheel_radius_m=0.048, half_track_m=0.21)
    same = TrueGeometry(0.048, 0.048, 0.21)
    plants = [Plant(PlantParams(robot)), Plant(PlantParams(robot, truth=same))]
    for duty in rng.uniform(-1.0, 1.0, (200, 2)):
        for plant in plants:
            plant.step(0.01, *duty)
    assert plants[0].x == plants[1].x


@pytest.mark.parametrize('counts, noise', [(3200, 0.0), (400, 0.0), (3200, 0.004)])
def test_odometry_covariance_is_what_the_encoders_give(counts, noise):
    """The twist covariance the odometry publishes matches its scatter on a steady run."""
    robot = RobotParams()
    plant = Plant(PlantParams(robot), encoder=EncoderParams(counts, noise), seed=4)
    odometry = EncoderOdometry(robot, counts)
    odometry.reset(plant.pose_p, plant.encoder_ticks())
    dt, speeds = 0.01, []
    for k in range(3000):
        plant.step(dt, 0.3, 0.25)
        odometry.update(plant.encoder_ticks(), dt)
        if k > 1000:   # at its steady speed
            v, w = plant.body_velocity
            speeds.append((odometry.v - v, odometry.w - w))
    scatter = np.var(np.array(speeds), axis=0)
    _, twist = encoder_covariances(robot, counts, noise, dt)
    assert scatter[0] == pytest.approx(twist[0], rel=0.25)
    assert scatter[1] == pytest.approx(twist[5], rel=0.25)


def test_noise_is_seeded():
    def ticks(seed):
        plant = Plant(encoder=EncoderParams(angle_noise_std_rad=0.01), seed=seed)
        plant.step(0.5, 0.5, 0.5)
        return [plant.encoder_ticks() for _ in range(20)]
    assert ticks(3) == ticks(3)
    assert ticks(3) != ticks(4)


@pytest.mark.firmware
@pytest.mark.parametrize('truth', [TrueGeometry(), TrueGeometry(0.0482, 0.0479, 0.2142)],
                         ids=['nominal wheels', 'true wheels'])
def test_the_harness_plant_in_c_equals_this_plant(tmp_path, rng, truth):
    """firmware/sim/plant.c (the simavr harness's robot) against wmr_sim/plant.py: 1e-9.

    A robot unlike the defaults, with a dead band, friction, a current limit, a sagging
    battery and coasting, on its nominal wheels and on true ones that differ (truth.*), on a
    random duty profile held over 50 us steps (the harness's step).
    """
    import subprocess
    from firmware_helpers import build, FIRMWARE
    from wmr_control.core.motor import MotorParams
    from wmr_control.core.robot import RobotParams
    from wmr_control.ros.params import model_values
    build()
    robot = RobotParams(mass_kg=14.3, inertia_kg_m2=3.1, wheel_radius_m=0.048,
                        half_track_m=0.21, com_offset_m=0.08, viscous_friction_N_m_s=0.02,
                        coulomb_friction_N_m=0.05)
    motor = MotorParams(armature_resistance_ohm=2.4, torque_constant_N_m_per_A=0.0127,
                        deadband_duty=0.06, battery_voltage_V=11.1, max_current_A=3.0,
                        battery_resistance_ohm=0.15)
    lines = [f'{name} {value!r}' for name, value in model_values(robot, motor).items()]
    lines += ['robot.coulomb_speed 0.05', 'start 0.3 -1.0 0.7', 'max_substep 0.001',
              f'truth.right_wheel_radius {truth.right_wheel_radius_m!r}',
              f'truth.left_wheel_radius {truth.left_wheel_radius_m!r}',
              f'truth.half_track {truth.half_track_m!r}']
    params_file = tmp_path / 'robot.txt'
    params_file.write_text('\n'.join(lines) + '\n')
    steps = 20000                                   # 1 s of 50 us steps
    duty = np.repeat(rng.uniform(-1.0, 1.0, (steps // 200, 2)), 200, axis=0)
    coast = np.repeat(rng.random((steps // 200, 2)) < 0.2, 200, axis=0)
    profile = '\n'.join(f'{5e-5!r} {float(r)!r} {float(l)!r} {int(cr)} {int(cl)}'
                        for (r, l), (cr, cl) in zip(duty, coast))
    result = subprocess.run([str(FIRMWARE / 'build' / 'host' / 'plant_replay'),
                             str(params_file)], input=profile, capture_output=True, text=True,
                            timeout=120, check=True)
    c_states = np.loadtxt(result.stdout.splitlines())
    plant = Plant(PlantParams(robot=robot, motor=motor, truth=truth),
                  start_pose_p=(0.3, -1.0, 0.7))
    states = []
    for (r, l), (cr, cl) in zip(duty, coast):
        plant.step(5e-5, r, l, coast_right=bool(cr), coast_left=bool(cl))
        states.append(plant.x)
    assert np.abs(np.array(states)[:, 3]).max() > 0.05      # it really moved
    assert_allclose(c_states, np.array(states), rtol=0, atol=1e-9)


def test_a_sagging_battery_slows_the_robot_as_its_current_draws_it_down():
    stiff = Plant(PlantParams(motor=MotorParams()))
    sagging = Plant(PlantParams(motor=MotorParams(battery_resistance_ohm=0.5)))
    stiff.step(0.01, 1.0, 1.0)
    sagging.step(0.01, 1.0, 1.0)
    # Each motor draws (V - K phi') / R at the step's end (close to the 5.5 A stall current
    # this early), and the battery gives 0.5 ohm times the two currents less.
    motor = MotorParams()
    speed = sagging.wheel_speeds_rad_s[0]
    current = (12.0 - motor.wheel_back_emf_V_s_per_rad * speed) / motor.armature_resistance_ohm
    assert current > 5.0
    assert sagging.battery_V == pytest.approx(12.0 - 0.5 * 2 * current, rel=1e-12)
    for _ in range(50):
        stiff.step(0.01, 1.0, 1.0)
        sagging.step(0.01, 1.0, 1.0)
    assert sagging.body_velocity[0] < stiff.body_velocity[0]
    assert stiff.battery_V == 12.0


def test_the_study_tracks_its_odometry_while_the_true_wheels_take_the_robot_elsewhere():
    from wmr_control.core.trajectories import FigureEight
    from wmr_sim.closed_loop import LoopConfig, simulate

    def true_error_m(truth):
        """Give the last 5 s of the true pose's position error (the study logs the truth)."""
        loop = LoopConfig(config='c', measurement='encoders', duration_s=30.0, truth=truth)
        log = simulate(FigureEight(), loop)
        return np.hypot(log.column('e_x'), log.column('e_y'))[-500:]
    # The controller tracks the encoder odometry either way; on nominal wheels the truth is
    # within the odometry's resolution of the reference, on the hidden wheels centimetres off.
    assert true_error_m(TrueGeometry()).max() < 0.0005
    assert true_error_m(TRUE_WHEELS).max() > 0.05
