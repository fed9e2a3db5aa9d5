"""Does the live viewer slow the control loop? The tracker with and without it, and clients.

    python -m bench.bench_viewer [--seconds 20]

The tracker (sim back end, configuration c, figure-eight, real_time_factor 1.0, 100 Hz) as a
process, four ways: no viewer; the viewer with no client; with a client that reads everything
(as the Foxglove app); with a client that subscribes to everything and never reads (each
client a process of its own). For each:
the tracker process's CPU (user + system over wall time), and the loop's timing seen from a
probe on tracking_error: for each control step, its arrival after the step before on the
wall clock less the 10 ms its stamp says (a step the loop held up arrives late): p50, p99
and max of that jitter.
"""

import argparse
import asyncio
import os
import resource
import subprocess
import sys
import threading
import time

from geometry_msgs.msg import Vector3Stamped
import numpy as np
import rclpy
import websockets

from bench import foxglove_client
from wmr_control.ros.convert import stamp_to_ns
from wmr_control.ros.runtime import init_context, lean_subscription, make_executor

PORT = 8797


async def _client(seconds: float, read: bool) -> int:
    """Subscribe to every channel; read (or not) for ``seconds``; give the bytes read."""
    socket_ = await foxglove_client.connect(PORT)
    total = 0
    async with socket_:
        await foxglove_client.subscribe_all(socket_)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if not read:
                await asyncio.sleep(0.1)
                continue
            try:
                total += len(await asyncio.wait_for(socket_.recv(), 0.5))
            except asyncio.TimeoutError:
                pass
            except websockets.ConnectionClosed:      # the run ended: its server with it
                break
    return total


def run(seconds: float, viewer: bool, client: str, domain: int):
    """Run the tracker once; give (CPU share, lateness p50 and p99 [ms], bytes to client)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    context = init_context(domain_id=domain)
    node = rclpy.create_node('bench_probe', context=context)
    arrivals = []
    lean_subscription(node, Vector3Stamped, 'tracking_error', lambda msg: arrivals.append(
        (time.monotonic_ns(), stamp_to_ns(msg.header.stamp))), 10000)
    executor = make_executor(context)
    executor.add_node(node)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)
    spinner = threading.Thread(target=spin)
    spinner.start()
    arguments = [sys.executable, '-m', 'wmr_control.cli.tracker', '--ros-args', '-p',
                 'trajectory:=figure8', '-p', f'duration:={seconds}', '-p',
                 'real_time_factor:=1.0']
    if viewer:
        arguments += ['-p', f'viewer:={PORT}']
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.monotonic()
    process = subprocess.Popen(arguments, env=env, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    received = 0
    if client != 'none':
        # In a process of its own: a client in this one would delay the probe's timestamps.
        watcher = subprocess.run([sys.executable, '-m', 'bench.bench_viewer', '--client',
                                  client, '--seconds', str(seconds)], capture_output=True,
                                 text=True, timeout=seconds * 3 + 60)
        received = int(watcher.stdout.strip() or 0)
    process.wait(timeout=seconds * 3 + 60)
    wall = time.monotonic() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    stop.set()
    spinner.join()
    node.destroy_node()
    context.try_shutdown()
    cpu = (after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime) / wall
    # Step to step: how much later than its stamp says each step arrived after the one
    # before (a one-off shift of the clocks moves every absolute lateness, not this).
    arrivals = np.array(arrivals, dtype=float).reshape(-1, 2)
    if len(arrivals) < 3:     # the probe heard (almost) nothing: say so, not a number
        raise RuntimeError(f'the probe heard {len(arrivals)} control steps of a {seconds:g} s '
                           'run: too short for the tracker and the probe to meet; run longer')
    jitter = np.abs(np.diff(arrivals[:, 0]) - np.diff(arrivals[:, 1])) * 1e-6
    return cpu, np.percentile(jitter, 50), np.percentile(jitter, 99), jitter.max(), received


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=20.0)
    parser.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', 150)),
                        help='first of the four ROS domains it uses, one a case (default: '
                        'ROS_DOMAIN_ID, else 150)')
    parser.add_argument('--client', choices=('reads', 'stuck'), default=None,
                        help='(internal) be the WebSocket client, print the bytes read')
    args = parser.parse_args()
    if args.client:
        print(asyncio.run(_client(args.seconds, read=args.client == 'reads')))
        return
    print(f'tracker, figure-eight, {args.seconds:g} s at real_time_factor 1.0, 100 Hz')
    print('| case | tracker CPU | step jitter p50 [ms] | p99 [ms] | max [ms] | bytes to the '
          'client |')
    print('|---|---|---|---|---|---|')
    cases = [('no viewer', False, 'none'), ('viewer, no client', True, 'none'),
             ('viewer, a client reading everything', True, 'reads'),
             ('viewer, a client that never reads', True, 'stuck')]
    for index, (name, viewer, client) in enumerate(cases):
        cpu, p50, p99, worst, received = run(args.seconds, viewer, client, args.domain + index)
        print(f'| {name} | {100 * cpu:.1f} % | {p50:.2f} | {p99:.2f} | {worst:.1f} | '
              f'{received:,} |', flush=True)


if __name__ == '__main__':
    main()
