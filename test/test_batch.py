"""The batch simulator gives every robot the single-robot simulator's run, to 1e-9."""

import dataclasses

import numpy as np
from numpy.testing import assert_allclose
import pytest

from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import RobotParams
from wmr_control.core.trajectories import FigureEight, Square
from wmr_control.errors import InvalidParameterError
from wmr_sim.batch import BatchModel, simulate_batch
from wmr_sim.closed_loop import LoopConfig, simulate


def _population(rng, count):
    robots, motors = [], []
    for _ in range(count):
        scale = rng.uniform(0.5, 1.5, 5)
        # The CoM offset too: tracking C, the model's C is not the plant's.
        robots.append(RobotParams(mass_kg=10 * scale[0], inertia_kg_m2=5 * scale[1],
                                  viscous_friction_N_m_s=0.02 * scale[2],
                                  coulomb_friction_N_m=0.1 * scale[3],
                                  com_offset_m=0.05 * scale[4]))
        motors.append(dataclasses.replace(MotorParams(), gear_ratio=float(rng.uniform(19, 60)),
                                          deadband_duty=float(rng.uniform(0, 0.05))))
    return robots, motors


@pytest.mark.parametrize('config, tracked_point, trajectory', [
    ('c', 'P', FigureEight()), ('b', 'C', FigureEight()), ('c', 'C', Square())])
def test_every_robot_matches_the_single_robot_simulator(rng, config, tracked_point, trajectory):
    robots, motors = _population(rng, 4)
    nominal = RobotParams(), MotorParams()
    batch = simulate_batch(trajectory, BatchModel.from_params(robots, motors), config,
                           controller=BatchModel.from_params([nominal[0]] * 4,
                                                             [nominal[1]] * 4),
                           tracked_point=tracked_point, duration_s=30.0)
    for index, (robot, motor) in enumerate(zip(robots, motors)):
        single = simulate(trajectory, LoopConfig(
            config=config, tracked_point=tracked_point, duration_s=30.0, robot=robot,
            motor=motor, controller_robot=nominal[0], controller_motor=nominal[1]))
        for name in ('e_x', 'e_y', 'e_theta', 'tau_right', 'tau_left'):
            assert_allclose(getattr(batch, name)[:, index], single.column(name), rtol=0,
                            atol=1e-9, err_msg=name)
        assert np.array_equal(batch.saturated[:, index], single.column('saturated') == 1.0)


def test_batch_metrics_are_the_study_metrics(rng):
    robots, motors = _population(rng, 2)
    batch = simulate_batch(FigureEight(), BatchModel.from_params(robots, motors), 'c',
                           duration_s=25.0)
    metrics = batch.metrics(settle_time_s=10.0)
    single = simulate(FigureEight(), LoopConfig(duration_s=25.0, robot=robots[1],
                                                motor=motors[1], settle_time_s=10.0)).metrics()
    for key, value in single.items():
        if isinstance(value, list) or key in ('resolution_m', 'steady_below_resolution'):
            continue       # intervals are per run; the batch has no encoders
        assert metrics[key][1] == pytest.approx(value, rel=1e-7, abs=1e-12), key


def test_batch_refuses_configuration_a_and_mismatched_lists():
    with pytest.raises(InvalidParameterError, match='configurations b and c'):
        simulate_batch(Square(), BatchModel.from_params([RobotParams()], [MotorParams()]), 'a')
    with pytest.raises(InvalidParameterError, match='1 robots but 2 motors'):
        BatchModel.from_params([RobotParams()], [MotorParams()] * 2)
