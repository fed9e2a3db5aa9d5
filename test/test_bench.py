"""Every benchmark runs, at a tiny size: none can break unseen.

docs/BENCHMARKS.md's figures come from them at their full size.
"""

from pathlib import Path
import subprocess
import sys

import pytest

REPO = Path(__file__).resolve().parents[1]

# Each bench/ script with arguments that make it quick; what its output must show.
TINY = {
    'bench_base': ['--grid', 'tiny'],
    'bench_base_firmware': ['--robots', '1.25', '--models', 'default', '--scenarios',
                            'step_v', '--short'],
    'bench_batch': ['--robots', '3', '--seconds', '0.2'],
    'bench_bringup': ['--robots', 'exact', '--faults', 'motor_reversed'],
    'bench_busy_host': ['--busy', '1', '--seconds', '2', '--cases',
                        'board raised, loop raised'],
    'bench_calibrate': ['--robots', '1', '--backend', 'sim', '--excitation-duration', '20'],
    'bench_path': ['--paths', 'hidden', '--levels', '40', '--repeats', '1'],
    'bench_closed_loop': ['--horizon', '0.02', '--repeats', '1', '--full', '0.05'],
    'bench_duty_latency': ['--count', '50'],
    'bench_firmware': ['--trials', '1', '--speed-seconds', '0.5'],
    'bench_fuzz': ['--count', '2000'],
    'bench_identification': ['--robots', '1', '--seconds', '8'],
    'bench_pipeline': ['--seconds', '1', '--jitter-seconds', '1'],
    'bench_recorder': ['--seconds', '0.5', '--rates', '200', '--tracker-seconds', '2'],
    'bench_serial': ['--pings', '20', '--seconds', '0.3'],
    'bench_supervisor': ['--onsets', '1', '--trajectories', 'circle', '--healthy-seconds',
                         '0.5', '--configs', 'c', '--rates', '100'],
    'bench_viewer': ['--seconds', '4'],
}
# Those that build or run the firmware (simavr, or its C on the host).
FIRMWARE = {'bench_base_firmware', 'bench_busy_host', 'bench_firmware', 'bench_fuzz',
            'bench_identification', 'bench_serial'}
# Those that run a pipeline at real time (real_time_factor 1): they take the time they
# simulate, and a second test beside them would slow what they measure.
REAL_TIME = {'bench_busy_host', 'bench_pipeline', 'bench_recorder', 'bench_viewer'}


def test_every_bench_script_has_a_tiny_run_here():
    scripts = {path.stem for path in (REPO / 'bench').glob('bench_*.py')}
    assert scripts == set(TINY), scripts ^ set(TINY)


@pytest.mark.parametrize('name', [
    pytest.param(name, marks=[pytest.mark.firmware] * (name in FIRMWARE)
                 + [pytest.mark.serial] * (name in REAL_TIME))
    for name in sorted(TINY)])
def test_a_bench_script_runs_at_a_tiny_size(name, ros_domain):
    result = subprocess.run([sys.executable, '-m', f'bench.{name}'] + TINY[name], cwd=REPO,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    assert 'Traceback' not in result.stderr
    assert result.stdout.strip(), 'it printed no figure'
