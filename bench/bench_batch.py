"""Batch simulator speed: N robots stepped together against N runs of the single-robot one.

The figure-eight, configuration c, 100 Hz control, 20 s, N = 1000 robots with the default
parameters; robot-steps per second = N x control steps / wall time. The numpy batch and the
numba engine (``simulate_batch(..., engine='numba')``: each robot's loop compiled, the robots
spread over the cores; on one thread and on all). The single-robot simulator is timed on 20
robots and its rate per robot-step taken as it is (it does not depend on N).
Both at the default RK4 sub-step (1 ms, 10 per control period) and at one RK4 step per period
(10 ms), with the largest difference in tracking error between the two.

    python -m bench.bench_batch [--profile] [--robots 1000] [--seconds 20]

--profile: where the 1 ms run spends its time (cProfile), at N = 1000 and 10,000: what a
faster batch simulator would have to remove.
"""

import argparse
import cProfile
import pstats
import time

import numpy as np

from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import RobotParams
from wmr_control.core.trajectories import FigureEight
from wmr_sim.batch import BatchModel, simulate_batch
from wmr_sim.closed_loop import LoopConfig, simulate


def profile() -> None:
    """Time the 1 ms run at two sizes and show the share of the plant's rate function."""
    for n in (1000, 10000):
        model = BatchModel.from_params([RobotParams()] * n, [MotorParams()] * n)
        profiler = cProfile.Profile()
        start = time.perf_counter()
        profiler.enable()
        batch = simulate_batch(FigureEight(), model, 'c', duration_s=5.0, max_substep_s=1e-3)
        profiler.disable()
        elapsed = time.perf_counter() - start
        stats = pstats.Stats(profiler).stats
        rates = next(value for key, value in stats.items() if key[2] == '_rates')
        calls, total = rates[1], rates[2]
        print(f'N = {n}: {n * batch.t.size / elapsed:,.0f} robot-steps/s at 1 ms; _rates '
              f'{calls} calls, {total / calls * 1e6:.0f} us each, {100 * total / elapsed:.0f} % '
              'of the run')


def timed_batch(trajectory, model, duration, substep, engine, threads=None):
    """Give robot-steps per second of one batch run (numba: with ``threads`` threads)."""
    if engine == 'numba':
        import numba
        numba.set_num_threads(threads)
    start = time.perf_counter()
    batch = simulate_batch(trajectory, model, 'c', duration_s=duration, max_substep_s=substep,
                           engine=engine)
    return model.size * batch.t.size / (time.perf_counter() - start), batch


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--profile', action='store_true')
    parser.add_argument('--robots', type=int, default=1000)
    parser.add_argument('--seconds', type=float, default=20.0)
    args = parser.parse_args()
    if args.profile:
        profile()
        return
    import numba
    n, duration = args.robots, args.seconds
    trajectory = FigureEight()
    model = BatchModel.from_params([RobotParams()] * n, [MotorParams()] * n)
    cores = numba.config.NUMBA_NUM_THREADS
    start = time.perf_counter()
    simulate_batch(trajectory, model, 'c', duration_s=0.02, engine='numba')
    compile_s = time.perf_counter() - start
    print(f'numpy {np.__version__}, numba {numba.__version__}; N = {n}, {duration:g} s at '
          f'100 Hz; numpy and the single-robot simulator on one core, numba on 1 and on '
          f'{cores} threads; the first numba call (compiling or loading the cache) '
          f'{compile_s:.2f} s')
    print('| simulator | RK4 sub-step | robot-steps/s | this / single |')
    print('|---|---|---|---|')
    results = {}
    for substep in (1e-3, 1e-2):
        start = time.perf_counter()
        for _ in range(20):
            single = simulate(trajectory, LoopConfig(duration_s=duration, max_substep_s=substep))
        single_rate = 20 * single.samples.shape[0] / (time.perf_counter() - start)
        rows = [('batch (numpy)', *timed_batch(trajectory, model, duration, substep, 'numpy'))]
        for threads in sorted({1, cores}):
            rows.append((f'batch (numba, {threads} thread{"s" if threads > 1 else ""})',
                         *timed_batch(trajectory, model, duration, substep, 'numba', threads)))
        results[substep] = rows[0][2]
        for label, rate, _ in rows:
            print(f'| {label} | {substep * 1e3:g} ms | {rate:,.0f} | '
                  f'{rate / single_rate:.1f} |')
        print(f'| single-robot, N runs | {substep * 1e3:g} ms | {single_rate:,.0f} | 1 |')
    difference = max(np.abs(getattr(results[1e-3], name) - getattr(results[1e-2], name)).max()
                     for name in ('e_x', 'e_y'))
    print(f'largest |e| difference between the two sub-steps: {difference:.1e} m')


if __name__ == '__main__':
    main()
