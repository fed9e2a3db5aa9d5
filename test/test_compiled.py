"""The numba engine runs the Python simulators' loop: the same logs to 1e-9, every feature on."""

import dataclasses
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import RobotParams
from wmr_control.core.trajectories import (Backward, Cut, FigureEight, ReferenceSample, Square,
                                           Trajectory)
from wmr_control.errors import InvalidCommandError, InvalidParameterError
from wmr_sim.batch import BatchModel, simulate_batch
from wmr_sim.closed_loop import ExternalPose, LOG_COLUMNS, LoopConfig, simulate
from wmr_sim.plant import TrueGeometry

# A plant with every feature on: friction of both kinds, a dead band, the driver's current
# limit, battery sag, true wheels that are not the nominal ones; controllers whose model is
# not the plant's, with a torque limit of their own; two RK4 sub-steps a period.
FULL = LoopConfig(
    rate_hz=100.0, duration_s=12.0, max_substep_s=0.006,
    robot=RobotParams(viscous_friction_N_m_s=0.02, coulomb_friction_N_m=0.08),
    motor=MotorParams(deadband_duty=0.04, max_current_A=2.5, battery_resistance_ohm=0.4),
    truth=TrueGeometry(right_wheel_radius_m=0.0502, left_wheel_radius_m=0.0499,
                       half_track_m=0.51),
    controller_robot=RobotParams(mass_kg=8.0, inertia_kg_m2=6.0, viscous_friction_N_m_s=0.01),
    controller_motor=MotorParams(deadband_duty=0.03, max_current_A=3.0),
    torque_limit_N_m=1.2)

# Each feature off in turn: the check below that it changes the run proves that the
# comparison covers it.
WITHOUT = {
    'friction': dict(robot=RobotParams()),
    'dead band': dict(motor=dataclasses.replace(FULL.motor, deadband_duty=0.0)),
    'current limit': dict(motor=dataclasses.replace(FULL.motor, max_current_A=0.0)),
    'battery sag': dict(motor=dataclasses.replace(FULL.motor, battery_resistance_ohm=0.0)),
    'true wheels': dict(truth=TrueGeometry()),
    'model mismatch': dict(controller_robot=None, controller_motor=None),
    'torque limit': dict(torque_limit_N_m=None),
}


def _assert_same_log(python, compiled):
    assert python.samples.shape == compiled.samples.shape
    for index, name in enumerate(LOG_COLUMNS):
        assert_allclose(compiled.samples[:, index], python.samples[:, index], rtol=0,
                        atol=1e-9, err_msg=name)
    if python.estimates is None:
        assert compiled.estimates is None
    else:   # configuration d: its estimates after every period
        assert_allclose(compiled.estimates, python.estimates, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize('config', ['b', 'c', 'd'])
@pytest.mark.parametrize('tracked_point', ['P', 'C'])
@pytest.mark.parametrize('trajectory', [FigureEight(), Cut(Square(), 60.0),
                                        Backward(FigureEight())],
                         ids=['figure-eight', 'square', 'figure-eight backward'])
def test_the_compiled_loop_logs_what_the_python_loop_logs(config, tracked_point, trajectory):
    loop = dataclasses.replace(FULL, config=config, tracked_point=tracked_point,
                               duration_s=None if isinstance(trajectory, Cut) else 12.0,
                               rate_hz=50.0 if isinstance(trajectory, Cut) else 100.0)
    python = simulate(trajectory, loop)
    compiled = simulate(trajectory, loop, engine='numba')
    _assert_same_log(python, compiled)
    if config == 'd':   # its model is not the plant's: the estimates move
        assert np.abs(python.estimates[-1] - python.estimates[0]).max() > 1e-3
    expected, metrics = python.metrics(), compiled.metrics()
    assert metrics.keys() == expected.keys()
    for key, value in expected.items():
        if isinstance(value, float):
            assert metrics[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
        else:   # saturation intervals (sample times), flags, figures that are absent
            assert metrics[key] == value, key


@pytest.mark.parametrize('feature', sorted(WITHOUT))
def test_every_plant_and_controller_feature_is_compiled(feature):
    loop = dataclasses.replace(FULL, config='c')
    without = dataclasses.replace(loop, **WITHOUT[feature])
    python = simulate(FigureEight(), without)
    _assert_same_log(python, simulate(FigureEight(), without, engine='numba'))
    # ... and the feature matters to this run, so the full-plant test above checks it.
    assert np.abs(python.samples - simulate(FigureEight(), loop).samples).max() > 1e-6


@pytest.mark.parametrize('config', ['b', 'c', 'd'])
@pytest.mark.parametrize('delay_steps', [1, 3])
def test_a_delayed_command_is_compiled(config, delay_steps):
    loop = dataclasses.replace(FULL, config=config, command_delay_steps=delay_steps)
    python = simulate(FigureEight(), loop)
    _assert_same_log(python, simulate(FigureEight(), loop, engine='numba'))
    undelayed = simulate(FigureEight(), dataclasses.replace(loop, command_delay_steps=0))
    assert np.abs(python.samples - undelayed.samples).max() > 1e-6


@pytest.mark.parametrize('config', ['c', 'd'])
def test_the_compiled_loop_at_the_paper_gains_and_one_khz(config):
    loop = LoopConfig(config=config, rate_hz=1000.0, duration_s=3.0)
    _assert_same_log(simulate(Square(), loop), simulate(Square(), loop, engine='numba'))


@pytest.mark.parametrize('change, named', [
    (dict(config='a'), "configuration 'a'"),
    (dict(measurement='encoders'), "measurement 'encoders'"),
    (dict(period_jitter=0.1), 'period jitter'),
    (dict(measurement='encoders', external_pose=ExternalPose()), 'measurement'),
])
def test_the_compiled_engine_refuses_what_it_does_not_run(change, named):
    loop = dataclasses.replace(LoopConfig(duration_s=1.0), **change)
    with pytest.raises(InvalidParameterError, match=f'engine numba cannot run {named}'):
        simulate(FigureEight(), loop, engine='numba')


def test_an_unknown_engine_or_a_plant_factory_is_refused():
    with pytest.raises(InvalidParameterError, match="engine must be one of .*'fortran'"):
        simulate(FigureEight(), LoopConfig(duration_s=1.0), engine='fortran')
    with pytest.raises(InvalidParameterError, match='give no plant_factory'):
        simulate(FigureEight(), LoopConfig(duration_s=1.0), engine='numba',
                 plant_factory=lambda params, pose: None)
    with pytest.raises(InvalidParameterError, match="engine must be one of .*'fortran'"):
        simulate_batch(FigureEight(), BatchModel.from_params([RobotParams()], [MotorParams()]),
                       engine='fortran')


class _BrokenAfter(Trajectory):
    """The figure-eight until ``after_s``, then a reference that is not a number."""

    def __init__(self, after_s):
        self._eight = FigureEight()
        self._after_s = after_s

    @property
    def duration_s(self):
        return 2.0

    def sample(self, t_s):
        if t_s < self._after_s:
            return self._eight.sample(t_s)
        return ReferenceSample(t_s, math.nan, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0)


@pytest.mark.parametrize('config', ['b', 'c'])
def test_a_non_finite_command_is_refused_by_both_engines(config):
    loop = LoopConfig(config=config)
    with pytest.raises(InvalidCommandError, match='must be finite'):
        simulate(_BrokenAfter(0.5), loop)
    with pytest.raises(InvalidCommandError, match=r'non-finite at t = 0.5 s'):
        simulate(_BrokenAfter(0.5), loop, engine='numba')
    model = BatchModel.from_params([RobotParams()] * 3, [MotorParams()] * 3)
    with pytest.raises(InvalidCommandError, match=r'non-finite at t = 0.5 s \(robot 0\)'):
        simulate_batch(_BrokenAfter(0.5), model, config, engine='numba')


@pytest.mark.parametrize('config, tracked_point', [('b', 'P'), ('c', 'C'), ('c', 'P')])
def test_the_compiled_batch_is_the_numpy_batch(rng, config, tracked_point):
    count = 6
    robots = [RobotParams(mass_kg=float(rng.uniform(6, 14)),
                          inertia_kg_m2=float(rng.uniform(3, 7)),
                          viscous_friction_N_m_s=float(rng.uniform(0, 0.03)),
                          coulomb_friction_N_m=float(rng.choice([0.0, rng.uniform(0, 0.1)])),
                          com_offset_m=float(rng.uniform(0.02, 0.08))) for _ in range(count)]
    motors = [MotorParams(gear_ratio=float(rng.uniform(19, 60)),
                          deadband_duty=float(rng.choice([0.0, rng.uniform(0, 0.05)])))
              for _ in range(count)]
    plant = BatchModel.from_params(robots, motors)
    controller = BatchModel.from_params([RobotParams()] * count, [MotorParams()] * count)
    arguments = dict(controller=controller, tracked_point=tracked_point, duration_s=20.0)
    numpy_run = simulate_batch(FigureEight(), plant, config, **arguments)
    compiled = simulate_batch(FigureEight(), plant, config, engine='numba', **arguments)
    for name in ('e_x', 'e_y', 'e_theta', 'tau_right', 'tau_left', 'tau_right_delivered',
                 'tau_left_delivered'):
        assert_allclose(getattr(compiled, name), getattr(numpy_run, name), rtol=0, atol=1e-9,
                        err_msg=name)
    assert np.array_equal(compiled.saturated, numpy_run.saturated)
    assert_allclose(compiled.t, numpy_run.t, rtol=0, atol=0)


# The open-loop plant (identification's): FULL's plant, duties held 0.3 to 1 s with
# reversals and braking, over uneven intervals, two sub-steps each.
def _held_duties(rng, n):
    levels = []
    while len(levels) < n:
        levels += [float(rng.uniform(-0.9, 0.9))] * int(rng.uniform(30, 100))
    return np.array(levels[:n])


@pytest.mark.parametrize('feature', [None] + sorted(set(WITHOUT) - {
    'model mismatch', 'torque limit'}))
def test_the_compiled_open_loop_counts_what_the_python_plant_counts(rng, feature):
    from wmr_sim import compiled
    from wmr_sim.plant import counts_for_duties, Plant, PlantParams
    loop = dataclasses.replace(FULL, **WITHOUT.get(feature, {}))
    params = PlantParams(loop.robot, loop.motor, truth=loop.truth)
    n = 2000
    t = np.concatenate(([0.0], np.cumsum(rng.uniform(0.005, 0.015, n))))
    right, left = _held_duties(rng, n), _held_duties(rng, n)
    angles = compiled.wheel_angles_for_duties(params, t, right, left, max_substep_s=0.006)
    plant = Plant(params, max_substep_s=0.006)
    expected = [plant.wheel_angles_rad]
    for k in range(n):
        plant.step(t[k + 1] - t[k], right[k], left[k])
        expected.append(plant.wheel_angles_rad)
    assert_allclose(angles, np.array(expected), rtol=0, atol=1e-9)
    for python, numba in zip(counts_for_duties(params, t, right, left, 1600, 0.006),
                             compiled.counts_for_duties(params, t, right, left, 1600, 0.006)):
        np.testing.assert_array_equal(numba, python)
    turned = np.diff(angles, axis=0)     # each wheel turned both ways, several turns
    assert (turned.max(axis=0) > 0.0).all() and (turned.min(axis=0) < 0.0).all()
    assert np.abs(angles).max() > 4 * math.pi


@pytest.mark.parametrize('arguments, named', [
    (dict(t_s=np.arange(5) * 0.01), 'N\\+1 times and N duties'),
    (dict(t_s=np.array([0.0, 0.01, 0.01, 0.03])), 'the times must increase'),
    (dict(duty_right=[0.1, math.nan, 0.1]), 'every duty must be finite'),
    (dict(max_substep_s=0.0), 'max_substep_s'),
])
def test_the_compiled_open_loop_names_bad_input(arguments, named):
    from wmr_sim import compiled
    from wmr_sim.plant import PlantParams
    given = dict(params=PlantParams(), t_s=np.arange(4) * 0.01, duty_right=[0.1] * 3,
                 duty_left=[0.2] * 3)
    given.update(arguments)
    with pytest.raises((InvalidParameterError, InvalidCommandError), match=named):
        compiled.wheel_angles_for_duties(**given)
    with pytest.raises(InvalidParameterError, match="actuation='duty'"):
        compiled.wheel_angles_for_duties(PlantParams(actuation='torque'), np.arange(4) * 0.01,
                                         [0.1] * 3, [0.2] * 3)
