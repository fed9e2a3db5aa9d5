"""Latency, timer jitter and CPU use of the ROS pipeline.

1. Latency from an odometry message to the wheel command it causes, two hops
   (odom -> kinematic_controller -> cmd_vel/cmd_accel -> dynamic_controller -> wheel_torque,
   wheel_duty), at 100 Hz and 500 Hz: a probe node publishes odometry on a wall-clock timer
   (poses on the circle, so the controllers compute real commands) and timestamps the
   wheel_torque message carrying the same stamp (wheel_duty follows it in the same callback).
   In one process (every node on one executor) and across processes (the
   trajectory publisher and both controllers in processes of their own).
2. Timer jitter of the control loop and CPU use of the whole pipeline: the tracker's pipeline
   (sim back end, configuration c, figure-eight) at real_time_factor 1.0 and 100 Hz; the sim
   plant's step timer is the loop's clock, and the jitter is its p99 deviation from the period.
   CPU is the process's user + system time over the wall time of the run.

    python -m bench.bench_pipeline [--seconds 20] [--jitter-seconds 30]   # WMR_EXECUTOR=events
    WMR_EXECUTOR=single python -m bench.bench_pipeline  # rclpy's SingleThreadedExecutor
"""

import argparse
import os
import resource
import signal
import subprocess
import sys
import time

from nav_msgs.msg import Odometry
import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from wmr_control.core.trajectories import Circle
from wmr_control.nodes.dynamic_controller import DynamicController
from wmr_control.nodes.kinematic_controller import KinematicController
from wmr_control.nodes.trajectory_publisher import TrajectoryPublisher
from wmr_control.ros.convert import fill_odometry, stamp_to_ns
from wmr_control.ros.runtime import init_context, lean_publisher, lean_subscription, make_executor

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


class Probe(Node):
    """Publishes odometry at a fixed rate and times the wheel command each one causes."""

    def __init__(self, rate_hz, **kwargs):
        super().__init__('latency_probe', **kwargs)
        self.circle = Circle()
        self.sent = {}
        self.latencies_ns = []
        self.publisher = lean_publisher(self, Odometry, 'odom', 10)
        lean_subscription(self, JointState, 'wheel_torque', self.torque_callback, 100)
        self.start_ns = None
        self.timer = self.create_timer(1.0 / rate_hz, self.tick_callback)

    def tick_callback(self):
        now = time.time_ns()
        if self.start_ns is None:
            self.start_ns = now
        sample = self.circle.sample((now - self.start_ns) * 1e-9)
        self.sent[now] = now
        self.publisher.publish(fill_odometry(Odometry(), now, 'odom', 'base_link',
                                             (sample.x_m, sample.y_m - 0.01, sample.theta_rad),
                                             sample.v_m_s, sample.w_rad_s))

    def torque_callback(self, msg):
        received = time.time_ns()
        sent = self.sent.pop(stamp_to_ns(msg.header.stamp), None)
        if sent is not None:
            self.latencies_ns.append(received - sent)


def _spin(executor, seconds):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)


def latency_in_process(rate_hz, seconds, domain):
    context = init_context(domain_id=domain)
    wall = [Parameter('use_sim_time', value=False)]
    nodes = [TrajectoryPublisher(context=context, parameter_overrides=wall + [
                 Parameter('trajectory', value='circle'), Parameter('duration', value=1e5),
                 Parameter('rate', value=float(rate_hz))]),
             KinematicController(context=context),
             DynamicController(context=context)]
    probe = Probe(rate_hz, context=context)
    executor = make_executor(context)
    for node in nodes + [probe]:
        executor.add_node(node)
    _spin(executor, 2.0)  # discovery and warm-up
    probe.latencies_ns.clear()
    _spin(executor, seconds)
    latencies = np.array(probe.latencies_ns) * 1e-6
    executor.shutdown()
    for node in nodes + [probe]:
        node.destroy_node()
    context.try_shutdown()
    return latencies


def latency_across_processes(rate_hz, seconds, domain):
    environment = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    commands = [
        ['wmr_control.nodes.trajectory_publisher', 'trajectory:=circle', 'duration:=100000.0',
         f'rate:={float(rate_hz)}'],
        ['wmr_control.nodes.kinematic_controller'],
        ['wmr_control.nodes.dynamic_controller'],
    ]
    processes = []
    for module, *params in commands:
        arguments = [sys.executable, '-m', module, '--ros-args']
        for param in params:
            arguments += ['-p', param]
        processes.append(subprocess.Popen(arguments, cwd=REPO, env=environment,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    context = init_context(domain_id=domain)
    probe = Probe(rate_hz, context=context)
    executor = make_executor(context)
    executor.add_node(probe)
    try:
        # The processes start, discover each other and warm up: until answers come (a
        # loaded machine takes longer than the 6 s this waits at least).
        deadline = time.monotonic() + 60.0
        _spin(executor, 6.0)
        while len(probe.latencies_ns) < 10 and time.monotonic() < deadline:
            _spin(executor, 0.5)
        probe.latencies_ns.clear()
        _spin(executor, seconds)
        latencies = np.array(probe.latencies_ns) * 1e-6
    finally:
        for process in processes:
            process.send_signal(signal.SIGINT)
        for process in processes:
            process.wait(timeout=20)
        executor.shutdown()
        probe.destroy_node()
        context.try_shutdown()
    return latencies


def jitter_and_cpu(seconds, domain):
    from wmr_control.cli import tracker as tracker_module
    from wmr_control.ros.runtime import spin_nodes
    from wmr_sim.sim_plant import SimPlant
    ticks = []
    original = SimPlant.step_timer_callback

    def timed_tick(self):
        ticks.append(time.perf_counter_ns())
        original(self)
    SimPlant.step_timer_callback = timed_tick
    try:
        context = init_context(['tracker', '--ros-args', '-p', 'real_time_factor:=1.0',
                                '-p', f'duration:={seconds}'], domain_id=domain)
        tracker = tracker_module.Tracker(context=context)
        nodes = tracker.build_pipeline()
        usage_before = resource.getrusage(resource.RUSAGE_SELF)
        wall_before = time.perf_counter()
        spin_nodes(context, nodes + [tracker], until=tracker.finished)
        wall = time.perf_counter() - wall_before
        usage_after = resource.getrusage(resource.RUSAGE_SELF)
    finally:
        SimPlant.step_timer_callback = original
    cpu = ((usage_after.ru_utime - usage_before.ru_utime)
           + (usage_after.ru_stime - usage_before.ru_stime))
    intervals_ms = np.diff(np.array(ticks[len(ticks) // 20:])) * 1e-6  # after start-up
    deviation = np.abs(intervals_ms - 10.0)
    return {'cpu_fraction': cpu / wall, 'wall_s': wall, 'ticks': len(intervals_ms),
            'jitter_p50_ms': float(np.percentile(deviation, 50)),
            'jitter_p99_ms': float(np.percentile(deviation, 99)),
            'jitter_max_ms': float(deviation.max())}


def _row(label, rate, latencies):
    return (f'| {label} | {rate} Hz | {latencies.size} | {np.median(latencies):.3f} | '
            f'{np.percentile(latencies, 99):.3f} | {latencies.max():.3f} |')


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=20.0)
    parser.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', 150)),
                        help='first of the three ROS domains it uses (default: '
                        'ROS_DOMAIN_ID, else 150)')
    parser.add_argument('--jitter-seconds', type=float, default=30.0,
                        help='of the real-time run (CPU and step jitter); at least --seconds')
    args = parser.parse_args()
    rows = []
    for rate in (100, 500):
        rows.append(_row('one process', rate, latency_in_process(rate, args.seconds,
                                                                 args.domain)))
        rows.append(_row('three processes + probe', rate,
                         latency_across_processes(rate, args.seconds, args.domain + 1)))
    print(f'executor: {os.environ.get("WMR_EXECUTOR", "events")}')
    print('Latency odom -> wheel command (two hops) [ms]')
    print('| nodes | control rate | samples | median | p99 | max |')
    print('|---|---|---|---|---|---|')
    print('\n'.join(rows))
    result = jitter_and_cpu(max(args.seconds, args.jitter_seconds), args.domain + 2)
    print()
    print(f'Pipeline at 100 Hz, real time, {result["wall_s"]:.1f} s: CPU '
          f'{100 * result["cpu_fraction"]:.1f} % of one core; step timer deviation from the '
          f'10 ms period over {result["ticks"]} ticks: median {result["jitter_p50_ms"]:.3f} ms, '
          f'p99 {result["jitter_p99_ms"]:.3f} ms, max {result["jitter_max_ms"]:.3f} ms')


if __name__ == '__main__':
    main()
