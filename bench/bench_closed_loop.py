"""Closed-loop simulation speed: the project's RK4 against scipy and python-control.

The same sampled-data loop (square, configuration c, 1 kHz control, wheel duty held over
each period) is stepped by three integrators through one and the same controller code
(``wmr_sim.closed_loop.simulate`` with its plant swapped):

  wmr_sim      the project's Plant: fixed-step RK4, one 1 ms sub-step per period;
  solve_ivp    scipy.integrate.solve_ivp(RK45) over each period, at the loosest tolerance
               (rtol 1e-4, 1e-5, ...; atol = rtol / 100) whose final pose is as accurate
               as wmr_sim's;
  python-ctrl  python-control's input_output_response over each period, chosen the same way.

Accuracy is the final position error against a reference run (RK4 at 10 us sub-steps).
The peers are slow, so every integrator is timed on the same first ``--horizon`` seconds and
wmr_sim also on the whole 200 s square; steps per second are per control period.

    python -m bench.bench_closed_loop [--horizon 5] [--repeats 3] [--full SECONDS]
"""

import argparse
import math
import platform
import time

import numpy as np

from wmr_control.core.trajectories import Square
from wmr_sim.closed_loop import LoopConfig, simulate
from wmr_sim.plant import mean_drive_torques, Plant, PlantParams, rate_function


class _PeerPlant:
    """A plant with Plant's interface whose step is done by an external solver."""

    def __init__(self, params: PlantParams, start_pose_p, solve):
        self.x = (start_pose_p[0], start_pose_p[1], start_pose_p[2], 0.0, 0.0, 0.0)
        self._rates = rate_function(params)
        self._model = Plant(params)._model      # the same drive, for the delivered torques
        self._solve = solve
        self.last_drive_torques_N_m = (0.0, 0.0)

    def step(self, dt_s, u_right, u_left):
        solution = self._solve(self._rates, self.x, dt_s, (u_right, u_left))
        x = tuple(float(value) for value in solution)
        self.last_drive_torques_N_m = mean_drive_torques(
            self._model, self._model.drive(u_right, u_left), self.x, x, dt_s)
        self.x = x

    @property
    def pose_p(self):
        return (self.x[0], self.x[1], math.remainder(self.x[2], 2 * math.pi))


def solve_ivp_step(rtol, atol):
    from scipy.integrate import solve_ivp

    def solve(rates, x, dt, u):
        result = solve_ivp(lambda t, state: rates(t, state, u), (0.0, dt), x, method='RK45',
                           rtol=rtol, atol=atol)
        return result.y[:, -1]
    return solve


def python_control_step(params, rtol, atol):
    import control
    rates = rate_function(params)
    system = control.nlsys(lambda t, x, u, p: np.array(rates(t, x, u)), None, states=6,
                           inputs=2, outputs=6, name='wmr')

    def solve(_rates, x, dt, u):
        response = control.input_output_response(
            system, [0.0, dt], np.array([[u[0], u[0]], [u[1], u[1]]]), np.array(x),
            solve_ivp_method='RK45', solve_ivp_kwargs={'rtol': rtol, 'atol': atol})
        return response.states[:, -1]
    return solve


def timed(label, loop, factory=None):
    start = time.perf_counter()
    log = simulate(Square(), loop, plant_factory=factory)
    elapsed = time.perf_counter() - start
    return {'label': label, 'steps': len(log.samples), 'seconds': elapsed,
            'steps_per_s': len(log.samples) / elapsed,
            'final': np.array([log.column('x')[-1], log.column('y')[-1]])}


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
    short = LoopConfig(config='c', rate_hz=1000.0, duration_s=args.horizon)
    reference = simulate(Square(), LoopConfig(config='c', rate_hz=1000.0,
                                              duration_s=args.horizon, max_substep_s=1e-5))
    reference_final = np.array([reference.column('x')[-1], reference.column('y')[-1]])
    params = PlantParams()
    full_label = ('wmr_sim RK4, whole 200 s square' if args.full is None
                  else f'wmr_sim RK4, first {args.full:g} s of the square')
    full_runs = sorted((timed(full_label, LoopConfig(config='c', rate_hz=1000.0,
                                                     duration_s=args.full))
                        for _ in range(args.repeats)), key=lambda row: row['steps_per_s'])
    full = full_runs[len(full_runs) // 2]
    full['error'] = None
    ours = timed(f'wmr_sim RK4, first {args.horizon:g} s', short)
    ours['error'] = float(np.linalg.norm(ours['final'] - reference_final))
    # The peers must be at least as accurate as wmr_sim (a floor of 1e-12 m: below that the
    # comparison measures rounding, not integration).
    target = max(ours['error'], 1e-12)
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
    import scipy
    print(f'python {platform.python_version()}, numpy {np.__version__}, scipy '
          f'{scipy.__version__}, control {control.__version__}; one process, one core; '
          f'median of {args.repeats} for the 200 s run')
    print('| integrator | control steps | wall time [s] | steps/s | wmr_sim / this | '
          'final position error vs reference [m] |')
    print('|---|---|---|---|---|---|')
    for row in (full, ours, scipy_row, control_row):
        error = 'n/a' if row['error'] is None else f'{row["error"]:.1e}'
        print(f'| {row["label"]} | {row["steps"]} | {row["seconds"]:.2f} | '
              f'{row["steps_per_s"]:,.0f} | {ours["steps_per_s"] / row["steps_per_s"]:.1f} | '
              f'{error} |')


if __name__ == '__main__':
    main()
