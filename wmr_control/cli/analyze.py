"""analyze: the study's metrics, figures and report from recorded bags alone.

    analyze out/run1 [out/run2 ...] [--out DIR] [--settle-time S]

Each argument is a bag folder (or its .mcap file) recorded by ``tracker -p record:=...`` or by
``recorder``. The metrics are computed from the topics (tracking_error, wheel_torque, and
the dynamic controller's last /diagnostics counters for the saturated fraction, the
tracker's run record for which steps saturated), over the
control steps up to the end of the run that the tracker wrote into the bag; so they equal
what the tracker printed for the same run. Several bags give a side-by-side comparison.
"""

import argparse
import json
import math
from pathlib import Path
import sys
from typing import Dict, List, Optional, Sequence

import numpy as np

from wmr_control.cli.report import metrics_table, Signals, write_figures, write_report
from wmr_control.cli.study import print_metrics
from wmr_control.core.kanayama import tracking_error
from wmr_control.core.metrics import tracking_metrics, true_pose_metrics
from wmr_control.core.robot import offset_pose
from wmr_control.errors import RecordingError, WmrError
from wmr_control.io.bag import mcap_file, reading, RUN_METADATA
from wmr_control.ros.convert import quaternion_to_yaw, stamp_to_ns

TOPICS = ['/tracking_error', '/reference', '/odom', '/cmd_vel', '/wheel_torque', '/joint_states',
          '/diagnostics', '/ground_truth']


class Run:
    """What one bag holds, by stamp [ns]."""

    def __init__(self, name: str):
        self.name = name
        self.errors: Dict[int, tuple] = {}
        self.references: Dict[int, tuple] = {}
        self.odometry: Dict[int, tuple] = {}
        self.truth: Dict[int, tuple] = {}           # a simulator's ground truth
        self.commands: Dict[int, tuple] = {}
        self.torques: Dict[int, tuple] = {}
        self.joint_efforts: Dict[int, tuple] = {}   # sim_plant's: delivered torques
        self.counters: Optional[Dict[str, int]] = None
        self.run: Dict[str, object] = {}


def _pose_twist(msg) -> tuple:
    pose = msg.pose.pose
    return (pose.position.x, pose.position.y, quaternion_to_yaw(pose.orientation),
            msg.twist.twist.linear.x, msg.twist.twist.angular.z)


def read_run(bag: Path) -> Run:
    """Decode the topics analysis needs (an incomplete bag must be recovered first)."""
    path = mcap_file(bag)
    run = Run(Path(bag).name)
    try:
        with reading(bag) as reader:
            for record in reader.iter_metadata():
                if record.name == RUN_METADATA:
                    run.run = {key: json.loads(value) for key, value in record.metadata.items()}
            for _, channel, _, msg in reader.iter_decoded_messages(topics=TOPICS):
                topic = channel.topic
                if topic == '/diagnostics':
                    for status in msg.status:
                        # Its counters' status (not its loop-timing one, which has none).
                        if status.name.startswith('dynamic_controller') and \
                                any(kv.key == 'commands' for kv in status.values):
                            run.counters = {kv.key: int(kv.value) for kv in status.values
                                            if kv.value.lstrip('-').isdigit()}
                    continue
                stamp = stamp_to_ns(msg.header.stamp)
                # The first message of a stamp is the one answering that control step; a
                # stop command may carry the same stamp after it.
                if topic == '/tracking_error':
                    run.errors.setdefault(stamp, (msg.vector.x, msg.vector.y, msg.vector.z))
                elif topic == '/reference':
                    run.references.setdefault(stamp, _pose_twist(msg))
                elif topic == '/odom':
                    run.odometry.setdefault(stamp, _pose_twist(msg))
                elif topic == '/ground_truth':
                    run.truth.setdefault(stamp, _pose_twist(msg))
                elif topic == '/cmd_vel':
                    run.commands.setdefault(stamp, (msg.twist.linear.x, msg.twist.angular.z))
                elif topic == '/wheel_torque' and len(msg.effort) == 2:
                    run.torques.setdefault(stamp, (msg.effort[1], msg.effort[0]))
                elif topic == '/joint_states' and len(msg.effort) == 2:
                    run.joint_efforts.setdefault(stamp, (msg.effort[1], msg.effort[0]))
    except OSError as error:
        raise RecordingError(f'cannot open {path}: {error.strerror}') from None
    if not run.errors:
        raise RecordingError(f'{bag}: no /tracking_error messages; was it recorded from the '
                             'pipeline?')
    return run


def _steps(run: Run) -> List[int]:
    stamps = sorted(run.errors)
    if run.run.get('duration_s') is not None:
        end = int(round(float(run.run['duration_s']) * 1e9))
        stamps = [stamp for stamp in stamps if 0 <= stamp <= end]
    return stamps


def _true_errors(run: Run, stamps: List[int]) -> Optional[np.ndarray]:
    """Give the true pose's errors (N, 3) against the recorded reference, if the bag has both."""
    if not all(stamp in run.truth and stamp in run.references for stamp in stamps):
        return None
    offset = (float(run.run.get('com_offset_m', 0.05))
              if run.run.get('tracked_point') == 'C' else 0.0)
    rows = []
    for stamp in stamps:
        pose = run.truth[stamp][:3]
        tracked = offset_pose(pose, offset) if offset else pose
        rows.append(tracking_error(tracked, run.references[stamp][:3]))
    return np.array(rows)


def metrics(run: Run, settle_time_s: Optional[float] = None) -> Dict[str, Optional[float]]:
    """Compute the study's metrics of a recorded run."""
    stamps = _steps(run)
    if len(stamps) < 2:
        raise RecordingError(f'{run.name}: fewer than 2 control steps recorded')
    t = np.array(stamps) * 1e-9
    errors = np.array([run.errors[stamp] for stamp in stamps])
    torques = None
    if run.torques:
        torques = np.array([run.torques.get(stamp, (math.nan, math.nan)) for stamp in stamps])
    settle = settle_time_s if settle_time_s is not None else float(
        run.run.get('settle_time_s', 20.0))
    delivered = None
    if run.joint_efforts and run.run.get('backend', 'sim') == 'sim':
        # sim_plant's effort at a stamp is the mean torque over the step that ended there:
        # what the previous stamp's command delivered (serial_bridge's effort is a duty).
        after = stamps[1:] + [2 * stamps[-1] - stamps[-2]]
        delivered = np.array([run.joint_efforts.get(later, (math.nan, math.nan))
                              for later in after])
    resolution = run.run.get('resolution_m')
    # The tracker's record says which steps saturated (no topic does: wheel_duty has no stamp).
    spans = run.run.get('saturation_intervals_s')
    saturated = None if spans is None else np.array(
        [any(start <= time < end for start, end in spans) for time in t])
    result = tracking_metrics(t, np.hypot(errors[:, 0], errors[:, 1]), errors[:, 2], delivered,
                              saturated, min(settle, t[-1]), commanded_torques_N_m=torques,
                              resolution_m=None if resolution is None else float(resolution))
    true_errors = _true_errors(run, stamps)
    if true_errors is not None:
        result.update(true_pose_metrics(t, true_errors, min(settle, t[-1]),
                                        None if resolution is None else float(resolution)))
    counters = run.counters
    result['saturation_fraction'] = (counters['saturated'] / counters['commands']
                                     if counters and counters.get('commands') else 0.0)
    return result


def signals(run: Run) -> Signals:
    """Columns for the report's figures (the tracked point's pose, as in the study)."""
    stamps = _steps(run)
    nan5 = (math.nan,) * 5
    offset = float(run.run.get('com_offset_m', 0.05)) if run.run.get('tracked_point') == 'C' \
        else 0.0
    odometry = np.array([run.odometry.get(stamp, nan5) for stamp in stamps])
    poses = np.array([offset_pose(tuple(row[:3]), offset) for row in odometry])
    references = np.array([run.references.get(stamp, nan5) for stamp in stamps])
    commands = np.array([run.commands.get(stamp, (math.nan, math.nan)) for stamp in stamps])
    torques = np.array([run.torques.get(stamp, (math.nan, math.nan)) for stamp in stamps])
    errors = np.array([run.errors[stamp] for stamp in stamps])
    return Signals({
        't': np.array(stamps) * 1e-9, 'x_ref': references[:, 0], 'y_ref': references[:, 1],
        'v_ref': references[:, 3], 'w_ref': references[:, 4], 'x': poses[:, 0], 'y': poses[:, 1],
        'v': odometry[:, 3], 'w': odometry[:, 4], 'v_cmd': commands[:, 0],
        'w_cmd': commands[:, 1], 'e_x': errors[:, 0], 'e_y': errors[:, 1],
        'e_theta': errors[:, 2], 'tau_right': torques[:, 0], 'tau_left': torques[:, 1]})


def build_parser() -> argparse.ArgumentParser:
    """Build the `analyze` command line."""
    parser = argparse.ArgumentParser(prog='analyze', description=__doc__.split('\n\n')[0])
    parser.add_argument('bags', nargs='+', help='bag folders (or .mcap files)')
    parser.add_argument('--out', default=None, help='folder for metrics.json, report.md, PNGs')
    parser.add_argument('--settle-time', type=float, default=None,
                        help='errors after this time [s] (default: what the run used)')
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of `analyze`."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        runs = [read_run(Path(bag)) for bag in args.bags]
        names = [run.name for run in runs]
        if len(set(names)) != len(names):
            names = [f'{index}:{name}' for index, name in enumerate(names)]
        results = {name: metrics(run, args.settle_time) for name, run in zip(names, runs)}
    except WmrError as error:
        parser.exit(2, f'analyze: error: {error}\n')
    for bag, run in zip(args.bags, runs):
        if not run.run:
            sys.stderr.write(
                f'analyze: warning: {bag} has no {RUN_METADATA} record (the tracker writes '
                'it; a bag of the recorder alone has none): the duration, tracked point, '
                'offset and settle time of the run are taken as the defaults\n')
    if len(runs) == 1:
        print_metrics(results[names[0]])
    else:
        sys.stdout.write(metrics_table(results) + '\n')
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / 'metrics.json').write_text(json.dumps(
            {name: {'run': run.run, 'metrics': results[name]} for name, run in zip(names, runs)},
            indent=2) + '\n', encoding='utf-8')
        figures = write_figures({name: signals(run) for name, run in zip(names, runs)}, out,
                                ', '.join(names))
        write_report(out, 'Recorded runs: ' + ', '.join(names),
                     [f'Bags: {", ".join(args.bags)}. Computed by `analyze` from the recorded '
                      'topics.'], results, figures)
        sys.stdout.write(f'wrote {out}/metrics.json, report.md and {", ".join(figures)}\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
