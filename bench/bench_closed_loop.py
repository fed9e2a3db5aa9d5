"""Closed-loop simulation speed: the compiled and Python loops against scipy and python-control.

The same sampled-data loop (the 200 s square, configuration c, 1 kHz control, wheel duty
held over each period) on a plant with every feature it has on (viscous and Coulomb
friction, a dead band, the driver's current limit, battery sag, true wheels that are not
the nominal ones), stepped four ways:

  numba        ``simulate(..., engine='numba')``: controllers and plant compiled
               (wmr_sim/compiled.py), fixed-step RK4, one 1 ms sub-step per period;
  Python       ``simulate``: the same equations in Python (the reference);
  solve_ivp    scipy.integrate.solve_ivp(RK45) over each period through the Python loop, at
               the loosest tolerance (rtol 1e-4, 1e-5, ...; atol = rtol / 100) whose final pose
               is as accurate as RK4's;
  python-ctrl  python-control's input_output_response over each period, chosen the same way.

Accuracy is the final position error against a reference run (RK4 at 10 us sub-steps).
The peers are slow, so every integrator is timed on the same first ``--horizon`` seconds and
the numba and Python loops also on the whole square; steps per second are per control
period. The numba loop's first call compiles it (or loads it from numba's cache): timed
apart, not in its rows.

    python -m bench.bench_closed_loop [--horizon 5] [--repeats 3] [--full SECONDS]
"""

import argparse
import dataclasses
import math
import platform
import time

import numpy as np

from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import RobotParams
from wmr_control.core.trajectories import Square
from wmr_sim.closed_loop import LoopConfig, simulate
from wmr_sim.plant import (mean_drive_torques, PlantModel, PlantParams, terminal_voltage,
                           TrueGeometry)

#: Every plant feature on; the controllers know the motors and friction, not the true wheels.
FULL_PLANT = LoopConfig(
    config='c', rate_hz=1000.0,
    robot=RobotParams(viscous_friction_N_m_s=0.01, coulomb_friction_N_m=0.05),
    motor=MotorParams(deadband_duty=0.04, max_current_A=4.0, battery_resistance_ohm=0.2),
    truth=TrueGeometry(right_wheel_radius_m=0.05025, left_wheel_radius_m=0.04975,
                       half_track_m=0.51))


class _PeerPlant:
    """A plant with Plant's interface whose step is done by an external solver.

    The drive, battery sag and delivered torques are Plant's own functions; only the
    integration over the period is the solver's.
    """

    def __init__(self, params: PlantParams, start_pose_p, solve):
        self.x = (start_pose_p[0], start_pose_p[1], start_pose_p[2], 0.0, 0.0, 0.0)
        self._model = PlantModel(params)
        self._solve = solve
        self.battery_V = params.motor.battery_voltage_V
        self.last_drive_torques_N_m = (0.0, 0.0)

    def step(self, dt_s, u_right, u_left):
        model = self._model
        drive = model.drive(u_right, u_left, battery_V=self.battery_V)

        def rates(t, x, u):
            return model.rates(x, *drive)
        solution = self._solve(rates, self.x, dt_s, (u_right, u_left), self.battery_V)
        x = tuple(float(value) for value in solution)
        self.last_drive_torques_N_m = mean_drive_torques(model, drive, self.x, x, dt_s)
        self.x = x
        self.battery_V = terminal_voltage(model, self.battery_V, (u_right, u_left),
                                          model.wheel_speeds(x[3], x[4]))

    @property
    def pose_p(self):
        return (self.x[0], self.x[1], math.remainder(self.x[2], 2 * math.pi))


def solve_ivp_step(rtol, atol):
    from scipy.integrate import solve_ivp

    def solve(rates, x, dt, u, _battery_V):
        result = solve_ivp(lambda t, state: rates(t, state, u), (0.0, dt), x, method='RK45',
                           rtol=rtol, atol=atol)
        return result.y[:, -1]
    return solve


def python_control_step(params, rtol, atol):
    import control
    model = PlantModel(params)

    # The input is the duty; the battery's terminal voltage over the period a parameter.
    def rates(t, x, u, p):
        return np.array(model.rates(x, *model.drive(u[0], u[1], battery_V=p['battery_V'])))
    system = control.nlsys(rates, None, states=6, inputs=2, outputs=6, name='wmr',
                           params={'battery_V': params.motor.battery_voltage_V})

    def solve(_rates, x, dt, u, battery_V):
        response = control.input_output_response(
            system, [0.0, dt], np.array([[u[0], u[0]], [u[1], u[1]]]), np.array(x),
            params={'battery_V': battery_V}, solve_ivp_method='RK45',
            solve_ivp_kwargs={'rtol': rtol, 'atol': atol})
        return response.states[:, -1]
    return solve


def timed(label, loop, factory=None, engine='python'):
    start = time.perf_counter()
    log = simulate(Square(), loop, plant_factory=factory, engine=engine)
    elapsed = time.perf_counter() - start
    return {'label': label, 'steps': len(log.samples), 'seconds': elapsed,
            'steps_per_s': len(log.samples) / elapsed,
            'final': np.array([log.column('x')[-1], log.column('y')[-1]])}


def median_of(repeats, label, loop, engine):
    runs = sorted((timed(label, loop, engine=engine) for _ in range(repeats)),
                  key=lambda row: row['steps_per_s'])
    return runs[len(runs) // 2]


def loosest_matching(label, short, make_factory, target, reference_final):
    """Time the peer at the loosest tolerance whose final error is within ``target``."""
    for rtol in (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11):
        row = timed(f'{label} rtol={rtol:g}', short, make_factory(rtol, rtol * 1e-2))
        row['error'] = float(np.linalg.norm(row['final'] - reference_final))
        if row['error'] <= target:
            return row
    return row


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--horizon', type=float, default=5.0)
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--full', type=float, default=None,
                        help='seconds of the long run (default: the whole 200 s square)')
    args = parser.parse_args()
    whole = dataclasses.replace(FULL_PLANT, duration_s=args.full)
    short = dataclasses.replace(FULL_PLANT, duration_s=args.horizon)
    reference = simulate(Square(), dataclasses.replace(short, max_substep_s=1e-5))
    reference_final = np.array([reference.column('x')[-1], reference.column('y')[-1]])
    params = PlantParams(FULL_PLANT.robot, FULL_PLANT.motor, truth=FULL_PLANT.truth)
    start = time.perf_counter()
    simulate(Square(), dataclasses.replace(FULL_PLANT, duration_s=0.01), engine='numba')
    compile_s = time.perf_counter() - start
    span = 'whole 200 s square' if args.full is None else f'first {args.full:g} s of the square'
    rows = [median_of(args.repeats, f'numba RK4, {span}', whole, 'numba'),
            median_of(1, f'Python RK4, {span}', whole, 'python')]
    for row in rows:
        row['error'] = None
    numba_short = timed(f'numba RK4, first {args.horizon:g} s', short, engine='numba')
    python_short = timed(f'Python RK4, first {args.horizon:g} s', short)
    for row in (numba_short, python_short):
        row['error'] = float(np.linalg.norm(row['final'] - reference_final))
    # The peers must be at least as accurate as RK4 (a floor of 1e-12 m: below that the
    # comparison measures rounding, not integration).
    target = max(python_short['error'], 1e-12)
    scipy_row = loosest_matching(
        f'scipy solve_ivp RK45, first {args.horizon:g} s', short,
        lambda rtol, atol: (lambda p, pose: _PeerPlant(p, pose, solve_ivp_step(rtol, atol))),
        target, reference_final)
    control_row = loosest_matching(
        f'python-control input_output_response, first {args.horizon:g} s', short,
        lambda rtol, atol: (lambda p, pose: _PeerPlant(
            p, pose, python_control_step(params, rtol, atol))),
        target, reference_final)
    import control
    import numba
    import scipy
    print(f'python {platform.python_version()}, numpy {np.__version__}, numba '
          f'{numba.__version__}, scipy {scipy.__version__}, control {control.__version__}; '
          f'one process, one core; median of {args.repeats} for the numba {span}; the '
          f'first call of the numba loop (compiling or loading the cache) {compile_s:.2f} s')
    print('| integrator | control steps | wall time [s] | steps/s | numba / this | '
          'final position error vs reference [m] |')
    print('|---|---|---|---|---|---|')
    for row in rows + [numba_short, python_short, scipy_row, control_row]:
        error = 'n/a' if row['error'] is None else f'{row["error"]:.1e}'
        ratio = (rows[0] if row in rows else numba_short)['steps_per_s'] / row['steps_per_s']
        print(f'| {row["label"]} | {row["steps"]} | {row["seconds"]:.2f} | '
              f'{row["steps_per_s"]:,.0f} | {ratio:.1f} | {error} |')


if __name__ == '__main__':
    main()
