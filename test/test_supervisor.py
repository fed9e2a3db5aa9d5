"""The feedback supervisor stops a miswired robot, and never a healthy one.

The faults are the plant's (wmr_sim.plant.WiringFault), the loop the study's
(closed_loop.simulate, where the supervisor is on by default, as on the robot's nodes).
"""

import numpy as np
import pytest

from bench.bench_supervisor import ROBOTS as BENCH_ROBOTS
from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import RobotParams
from wmr_control.core.supervisor import FeedbackSupervisor, SupervisorLimits
from wmr_control.core.trajectory_catalog import make_trajectory
from wmr_control.errors import InvalidParameterError
from wmr_sim.closed_loop import compiled_support, LoopConfig, simulate
from wmr_sim.plant import EncoderParams, Plant, PlantParams, WiringFault

ONSET_S = 3.0
# The robots of the no-false-alarm target: 25 % off the model either way, a dead
# band and friction the model lacks, a weaker motor (the bench's, too).
UNKNOWN_ROBOTS = {name: robot for name, robot in BENCH_ROBOTS.items() if name != 'exact'}


def _run(faults=(), trajectory='figure8', duration_s=ONSET_S + 2.0, **loop):
    loop.setdefault('measurement', 'encoders')
    return simulate(make_trajectory(trajectory), LoopConfig(faults=tuple(faults),
                                                            duration_s=duration_s, **loop))


def _moved_after(log, onset_s):
    """How far P got from where it was at ``onset_s``, at most, until the run's end [m]."""
    t, x, y = log.column('t'), log.column('x'), log.column('y')
    at = int(np.searchsorted(t, onset_s))
    return float(np.hypot(x[at:] - x[at], y[at:] - y[at]).max())


@pytest.mark.parametrize('wheel', ['right', 'left'])
@pytest.mark.parametrize('kind, named', [('encoder_reversed', 'reversed'),
                                         ('motor_reversed', 'reversed'),
                                         ('encoder_dead', 'no_counts')])
def test_a_fault_mid_run_stops_the_motors_within_150_ms_and_5_cm(kind, named, wheel):
    log = _run([WiringFault(kind, wheel, ONSET_S)])
    fault = log.fault
    assert fault is not None and (fault.kind, fault.wheel) == (named, wheel)
    t = log.column('t')
    stopped = t > fault.t_s + 1e-9          # from the period after the finding
    zero_from = t[stopped][0]
    assert zero_from - ONSET_S <= 0.150 + 1e-9
    for column in ('duty_right', 'duty_left'):
        assert np.all(log.column(column)[stopped] == 0.0)
    assert _moved_after(log, ONSET_S) <= 0.05
    assert fault.message.startswith(f'{wheel} wheel: {named}')


@pytest.mark.parametrize('fault, named', [
    (WiringFault('encoder_reversed', 'left'), ('reversed', 'left')),
    (WiringFault('motor_reversed', 'right'), ('reversed', 'right')),
    (WiringFault('encoder_dead', 'right'), ('no_counts', 'right')),
    (WiringFault('motors_swapped'), ('reversed', None)),
    (WiringFault('encoders_swapped'), ('reversed', None)),
])
def test_a_robot_miswired_from_the_start_stops_before_it_has_gone_5_cm(fault, named):
    log = _run([fault], duration_s=2.0)
    assert log.fault is not None and log.fault.kind == named[0]
    if named[1] is not None:
        assert log.fault.wheel == named[1]
    assert log.fault.t_s <= 0.1
    assert _moved_after(log, 0.0) <= 0.05


@pytest.mark.parametrize('rate_hz', [10.0, 100.0])
@pytest.mark.parametrize('config', ['b', 'c', 'd'])
@pytest.mark.parametrize('robot', sorted(UNKNOWN_ROBOTS))
def test_no_false_alarm_on_robots_the_model_does_not_know(robot, config, rate_hz):
    log = _run(trajectory='figure8', duration_s=None, config=config, rate_hz=rate_hz,
               encoder=EncoderParams(angle_noise_std_rad=0.005),
               controller_robot=RobotParams(), controller_motor=MotorParams(),
               **UNKNOWN_ROBOTS[robot])
    assert log.fault is None, log.fault.message


def _feed(supervisor, plant, duties, seconds, dt=0.01, push_m_s=None):
    """Drive ``plant`` at ``duties`` as a bridge would tell the supervisor; the fault or None.

    ``push_m_s``: a hand sets the robot going at this speed again before every period.
    """
    scale = supervisor.count_rad            # counts to radians as configured, as a bridge does
    for _ in range(int(round(seconds / dt))):
        if push_m_s is not None:
            plant.x = plant.x[:3] + (push_m_s, 0.0, plant.x[5])
        plant.step(dt, *duties)
        counts = plant.encoder_ticks()
        found = supervisor.update(plant.t_s, duties, (counts[0] * scale, counts[1] * scale))
        if found is not None:
            return found
    return None


def test_a_robot_pushed_by_hand_while_it_holds_a_stop_is_no_fault():
    """Zero duty (braking) while a hand pushes the robot along at 0.3 m/s, then lets go."""
    plant = Plant(PlantParams(), encoder=EncoderParams(1600))
    supervisor = FeedbackSupervisor(RobotParams(), MotorParams(), 1600)

    assert _feed(supervisor, plant, (0.0, 0.0), 1.0, push_m_s=0.3) is None
    assert _feed(supervisor, plant, (0.0, 0.0), 1.0) is None


def test_a_lifted_wheel_spinning_up_faster_than_the_model_says_is_no_fault():
    """The robot on blocks: a fifth of its mass and inertia, full duty forward then back."""
    light = RobotParams(mass_kg=2.0, inertia_kg_m2=0.25)
    plant = Plant(PlantParams(light), encoder=EncoderParams(1600))
    supervisor = FeedbackSupervisor(RobotParams(), MotorParams(), 1600)
    assert _feed(supervisor, plant, (1.0, 1.0), 1.0) is None
    assert _feed(supervisor, plant, (-1.0, -1.0), 1.0) is None
    assert _feed(supervisor, plant, (1.0, -1.0), 1.0) is None


def test_a_fault_is_latched_until_cleared_and_the_robot_runs_again():
    plant = Plant(PlantParams(), encoder=EncoderParams(1600),
                  faults=[WiringFault('encoder_dead', 'left', 0.5)])
    supervisor = FeedbackSupervisor(RobotParams(), MotorParams(), 1600)
    fault = _feed(supervisor, plant, (0.5, 0.5), 2.0)
    assert fault is not None and (fault.kind, fault.wheel) == ('no_counts', 'left')
    assert 0.5 < fault.t_s <= 0.6
    assert _feed(supervisor, plant, (0.5, 0.5), 0.5) is None and supervisor.fault == fault
    plant.faults = ()                              # the plug pushed back in
    supervisor.clear()
    assert supervisor.fault is None
    assert _feed(supervisor, plant, (0.5, 0.5), 1.0) is None


def test_counts_faster_than_the_motor_can_turn_are_named_overspeed():
    plant = Plant(PlantParams(), encoder=EncoderParams(1600))
    supervisor = FeedbackSupervisor(RobotParams(), MotorParams(), 400)   # set 4x too low
    fault = _feed(supervisor, plant, (1.0, 1.0), 2.0)
    assert fault is not None and fault.kind == 'overspeed'
    assert 'counts_per_rev' in fault.message


def test_the_compiled_engine_refuses_faults_it_would_not_stop():
    assert 'wiring faults' in compiled_support(LoopConfig(faults=(WiringFault('encoder_dead'),)))


@pytest.mark.parametrize('make, named', [
    (lambda: WiringFault('encoder_flipped'), 'WiringFault.kind must be one of'),
    (lambda: WiringFault('encoder_dead', 'middle'), "WiringFault.wheel must be 'right'"),
    (lambda: WiringFault('encoder_dead', 'left', -1.0), 'from_s'),
    (lambda: SupervisorLimits(window_s=0.0), 'window_s'),
    (lambda: SupervisorLimits(overspeed_factor=0.9), 'overspeed_factor must be > 1'),
    (lambda: FeedbackSupervisor(RobotParams(), MotorParams(), 0), 'counts_per_rev'),
])
def test_bad_fault_and_supervisor_settings_are_named(make, named):
    with pytest.raises(InvalidParameterError, match=named):
        make()


# Teleop at the motors' limit, a key every 0.1 s: full ahead, full turn both ways, full back.
LIMIT_KEYS = [(0.1, 1.0, 0.0), (0.1, 0.0, 4.0), (0.1, -1.0, 0.0), (0.1, 0.0, -4.0)] * 15


@pytest.mark.parametrize('robot', sorted(UNKNOWN_ROBOTS))
def test_no_false_alarm_under_10_hz_teleop_at_the_motors_limit(robot):
    from wmr_sim.base_loop import ENCODER_LAG_S, ModelBase, run_base, teleop_driver
    unknown = UNKNOWN_ROBOTS[robot]
    run = run_base(PlantParams(unknown['robot'], unknown['motor']),
                   ModelBase(RobotParams(), MotorParams(), measurement_lag_s=ENCODER_LAG_S),
                   teleop_driver(LIMIT_KEYS), 7.0, nominal_robot=RobotParams(),
                   encoder=EncoderParams(1600, 0.005))
    duties = np.abs(np.concatenate([run.column('duty_right'), run.column('duty_left')]))
    assert duties.max() >= 0.99                          # the motors at their limit
    assert run.fault is None, run.fault.message


def test_teleop_on_a_dead_encoder_stops_within_150_ms_and_5_cm():
    """At 0.3 m/s, the figure-eight's speed.

    Zero duty brakes the motors (their back-EMF shorted): from v the robot rolls about
    v x 0.13 s more, so 5 cm holds up to about 0.3 m/s (7.6 cm from 0.5 m/s).
    """
    from wmr_sim.base_loop import ENCODER_LAG_S, ModelBase, run_base, teleop_driver
    run = run_base(PlantParams(), ModelBase(RobotParams(), MotorParams(),
                                            measurement_lag_s=ENCODER_LAG_S),
                   teleop_driver([(4.0, 0.3, 0.3)]), 4.0, encoder=EncoderParams(1600),
                   faults=[WiringFault('encoder_dead', 'right', 2.0)])
    assert run.fault is not None and (run.fault.kind, run.fault.wheel) == ('no_counts', 'right')
    t = run.column('t')
    zero = (run.column('duty_right') == 0.0) & (run.column('duty_left') == 0.0)
    assert np.all(zero[t > run.fault.t_s + 1e-9])          # from the period it was found in
    assert run.fault.t_s - 2.0 <= 0.150
    at = int(np.searchsorted(t, 2.0))
    x, y = run.column('x'), run.column('y')
    assert np.hypot(x[at:] - x[at], y[at:] - y[at]).max() <= 0.05
