"""Recorder throughput, CPU, and bag size.

1. Throughput: a publisher process sends TwistStamped on cmd_vel (small, 60 bytes of CDR) or
   Odometry on odom (larger, 720 bytes) at a fixed rate for ``--seconds``; the `recorder`
   process records them; a message counts as dropped if it is not in the closed bag. The
   rate is raised until messages are dropped.
2. CPU of the recorder at the tracker's own message rate, and the bag size per minute: the
   tracker pipeline (figure-eight, config c, 100 Hz, real time) with ``record``; the
   recorder runs on its own thread, so its CPU is read from that thread's clock.

    python -m bench.bench_recorder [--seconds 5] [--rates 1000 5000 ...] [--tracker-seconds 30]
"""

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import threading
import time

from wmr_control.io.bag import read_summary

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

PUBLISHER = textwrap.dedent("""
    import sys, time
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from wmr_control.ros.runtime import init_context, make_executor
    kind, rate, seconds = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
    if kind == 'twist':
        from geometry_msgs.msg import TwistStamped as T
        topic = 'cmd_vel'
    else:
        from nav_msgs.msg import Odometry as T
        topic = 'odom'
    context = init_context()
    node = Node('blaster', context=context)
    publisher = node.create_publisher(T, topic, QoSProfile(depth=1000,
                                      reliability=ReliabilityPolicy.RELIABLE))
    executor = make_executor(context)
    executor.add_node(node)
    deadline = time.monotonic() + 10
    while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    time.sleep(1.0)
    message = T()
    sent = 0
    start = time.perf_counter()
    while True:
        now = time.perf_counter() - start
        if now >= seconds:
            break
        due = int(now * rate) + 1
        while sent < due:
            message.header.stamp.nanosec = sent % 1000000000
            publisher.publish(message)
            sent += 1
        time.sleep(0.0005)
    time.sleep(1.0)
    print(sent)
""")


def throughput(kind, rate, seconds, domain):
    environment = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    folder = tempfile.mkdtemp()
    bag = os.path.join(folder, 'bag')
    topic = 'cmd_vel' if kind == 'twist' else 'odom'
    recorder = subprocess.Popen(
        [sys.executable, '-m', 'wmr_control.nodes.recorder', '--ros-args', '-p', f'bag:={bag}',
         '-p', f'topics:=[{topic}]'], cwd=REPO, env=environment, stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL)
    time.sleep(2.0)
    publisher = subprocess.run([sys.executable, '-c', PUBLISHER, kind, str(rate), str(seconds)],
                               cwd=REPO, env=environment, capture_output=True, text=True,
                               timeout=seconds + 60)
    recorder.send_signal(signal.SIGINT)
    recorder.wait(timeout=30)
    sent = int(publisher.stdout.split()[-1])
    recorded = read_summary(bag).get('/' + topic, 0)
    shutil.rmtree(folder)
    return sent, recorded


def tracker_cpu_and_size(seconds, domain):
    from wmr_control.cli import tracker as tracker_module
    from wmr_control.nodes.recorder import BATCH_S
    from wmr_control.ros.runtime import BackgroundSpinner, init_context, spin_nodes
    folder = tempfile.mkdtemp()
    bag = os.path.join(folder, 'run')
    context = init_context(['tracker', '--ros-args', '-p', 'real_time_factor:=1.0', '-p',
                            f'duration:={seconds}', '-p', f'record:={bag}'], domain_id=domain)
    tracker = tracker_module.Tracker(context=context)
    nodes = tracker.build_pipeline()
    spinner = BackgroundSpinner(context, tracker.pipeline.recorder, batch_s=BATCH_S)
    cpu = {}
    run = spinner._run

    def timed_run():
        start = time.thread_time()
        run()
        cpu['seconds'] = time.thread_time() - start
    spinner._run = timed_run
    spinner._thread = threading.Thread(target=timed_run, daemon=True)
    spinner.start()
    wall = time.perf_counter()
    spin_nodes(context, nodes + [tracker], until=tracker.finished, background=[spinner])
    wall = time.perf_counter() - wall
    counts = read_summary(bag)
    size = sum(os.path.getsize(os.path.join(bag, name)) for name in os.listdir(bag))
    shutil.rmtree(folder)
    return cpu['seconds'] / wall, sum(counts.values()) / wall, size / wall * 60


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=5.0)
    parser.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', 190)),
                        help='first of the two ROS domains it uses (default: '
                        'ROS_DOMAIN_ID, else 190)')
    parser.add_argument('--rates', type=int, nargs='+',
                        default=[1000, 5000, 10000, 20000, 50000], help='msg/s to try')
    parser.add_argument('--tracker-seconds', type=float, default=30.0)
    args = parser.parse_args()
    from wmr_control.nodes.recorder import BATCH_S
    print(f'recorder: its own SingleThreadedExecutor and thread, taking messages every '
          f'{BATCH_S * 1000:g} ms; {args.seconds:g} s per rate')
    print('| message | rate [msg/s] | sent | recorded | dropped |')
    print('|---|---|---|---|---|')
    for kind in ('twist', 'odometry'):
        for rate in args.rates:
            sent, recorded = throughput(kind, rate, args.seconds, args.domain)
            print(f'| {kind} | {rate} | {sent} | {recorded} | {sent - recorded} |', flush=True)
            if recorded < sent:
                break
    cpu, message_rate, bytes_per_minute = tracker_cpu_and_size(args.tracker_seconds,
                                                               args.domain + 1)
    print(f'\ntracker run (100 Hz, real time, {args.tracker_seconds:g} s): {message_rate:.0f} '
          'msg/s recorded, recorder '
          f'thread CPU {100 * cpu:.1f} % of one core, bag {bytes_per_minute / 1e6:.2f} MB per '
          'minute')


if __name__ == '__main__':
    main()
