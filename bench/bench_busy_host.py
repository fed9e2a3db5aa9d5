"""The figure-eight through the firmware on a busy host (issue 35): who gets the CPU.

    python -m bench.bench_busy_host [--busy 4] [--seconds 30] [--cases ...]

The tracker (backend serial, configuration c, the default robot) drives the firmware in
simavr while ``--busy`` processes spin at normal priority. Each case says who runs above
them: the board (the harness at SCHED_FIFO 60, as tests run it: a board on its own silicon
is never starved by the host) and the loop (the tracker's realtime_priority: 50 raises it, as root
here; 0 leaves it at normal priority). Scored on the true pose, a motion capture of the
harness: steady RMS and max error, the saturated share of the steps; the harness's largest
lag behind real time; and whether the loop stopped the robot itself, too late for it
(dynamic_controller's ``late_stop``: the tracker then exits 1 and says why).
"""

import argparse
import json
import os
from pathlib import Path
import re
import subprocess
import sys
import tempfile
from typing import Dict, List, Sequence

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))
from firmware_helpers import Harness, motion_capture, REPO  # noqa: E402,I100

#: name -> (the board raised, the loop's realtime_priority).
CASES = {
    'board raised, loop raised': (True, 50),
    'board raised, loop normal': (True, 0),
    'board normal, loop normal': (False, 0),
}


def run_case(board_raised: bool, loop_priority: int, busy: int, seconds: float,
             folder: Path, domain: int) -> Dict:
    """Run one case; give the tracker's metrics, its CPU-priority line and the harness lag."""
    harness = Harness(folder / 'link', raised=board_raised).start()
    spinners = [subprocess.Popen([sys.executable, '-c', 'while True: pass'])
                for _ in range(busy)]
    report = folder / 'run.json'
    try:
        with motion_capture(harness, domain):
            result = subprocess.run(
                [sys.executable, '-m', 'wmr_control.cli.tracker', '--ros-args', '-p',
                 'backend:=serial', '-p', f'port:={harness.link}', '-p', 'trajectory:=figure8',
                 '-p', f'duration:={seconds!r}', '-p', 'true_pose:=mocap', '-p',
                 f'json:={report}', '-p', f'realtime_priority:={loop_priority}'],
                cwd=REPO, capture_output=True, text=True, timeout=120 + 2 * seconds,
                env=dict(os.environ, ROS_DOMAIN_ID=str(domain)))
        lag_ms = float(harness.profile()['max_lag_us']) / 1e3    # since the board's start
    finally:
        for spinner in spinners:
            spinner.kill()
            spinner.wait(timeout=10)
        harness.stop()
    stopped = result.returncode == 1 and 'too late for the loop' in result.stderr
    steps = re.search(r'stopped by a host too late after (\d+) control steps', result.stderr)
    if result.returncode != 0 and not stopped:
        raise RuntimeError(f'the tracker failed ({result.returncode}): {result.stderr[-2000:]}')
    priority = next((line.split('CPU priority: ', 1)[1] for line in result.stderr.splitlines()
                     if 'CPU priority: ' in line), 'not said')
    return {'metrics': json.loads(report.read_text())['metrics'], 'priority': priority,
            'max_lag_ms': lag_ms, 'stopped': stopped,
            'stopped_after_steps': int(steps.group(1)) if steps else None}


def table(rows: Sequence[Dict]) -> str:
    """Give the rows as a markdown table."""
    lines = ['| case | loop got | steady RMS, true pose [mm] | max [mm] | saturated steps | '
             'worst second saturated | harness max lag [ms] | the loop stopped it |',
             '|---|---|---|---|---|---|---|---|']
    for row in rows:
        metrics = row['metrics']
        saturated = '' if metrics is None else (
            f"{100 * metrics['saturation_fraction']:.1f} % | "
            f"{100 * metrics['worst_second_saturation_fraction']:.1f} %")
        if metrics is None:
            scores = '- | - | - | -'
        elif row['stopped']:           # cut short: its errors say nothing of the tracking
            scores = f'- | - | {saturated}'
        else:
            scores = (f"{metrics['true_rms_position_error_m'] * 1e3:.3f} | "
                      f"{metrics['true_max_position_error_m'] * 1e3:.3f} | {saturated}")
        lines.append(f"| {row['case']} | {row['priority']} | {scores} | "
                     f"{row['max_lag_ms']:.1f} | {_stopped(row)} |")
    return '\n'.join(lines)


def _stopped(row: Dict) -> str:
    if not row['stopped']:
        return 'no'
    steps = row['stopped_after_steps']
    return 'yes, too late' + ('' if steps is None else f', after {steps} control steps')


def main(argv=None) -> int:
    """Measure the cases and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--busy', type=int, default=4, help='processes spinning beside it')
    parser.add_argument('--seconds', type=float, default=30.0, help='of the figure-eight')
    parser.add_argument('--cases', nargs='+', choices=sorted(CASES), default=list(CASES))
    parser.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', 77)))
    args = parser.parse_args(argv)
    rows: List[Dict] = []
    for name in args.cases:
        with tempfile.TemporaryDirectory() as folder:
            row = run_case(*CASES[name], args.busy, args.seconds, Path(folder), args.domain)
            rows.append({'case': name, **row})
    print(f'{args.busy} processes spinning beside it; the figure-eight for {args.seconds:g} s, '
          'configuration c, through the firmware in simavr; os.cpu_count() '
          f'{os.cpu_count()}')
    print(table(rows))
    return 0


if __name__ == '__main__':
    sys.exit(main())
