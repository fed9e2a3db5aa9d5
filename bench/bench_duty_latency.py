"""wheel_duty to the UART: how long a published duty takes to reach the serial port.

    python -m bench.bench_duty_latency [--count 2000] [--rate 100]

The serial_bridge node runs in this process against a stand-in firmware on a pty (it answers
HELLO and sends telemetry at 100 Hz echoing the last duty's seq, as the firmware does, so the
bridge is as busy as on a robot and sends each duty once the last is echoed). A second node
publishes wheel_duty at --rate; a thread on the pty's other end timestamps the arrival of
each SET_DUTY frame. The latency is arrival minus publish: an upper bound of the bridge's
own share (receipt to UART), since it also holds the DDS hop and the executor's wake-up.
"""

import argparse
import os
import statistics
import threading
import time
import tty

from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray

from wmr_control.io import protocol
from wmr_control.nodes.serial_bridge import SerialBridge
from wmr_control.ros.runtime import init_context, make_executor


class FakeFirmware:
    """The firmware's side of the link, just enough for the bridge: HELLO and telemetry."""

    def __init__(self):
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        self.arrivals = {}            # left duty (1/10000) -> arrival time [ns]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        decoder = protocol.FrameDecoder()
        os.set_blocking(self.master, False)
        next_telemetry = time.monotonic()
        seq = last_duty_seq = 0
        while not self._stop.is_set():
            try:
                data = os.read(self.master, 4096)
            except BlockingIOError:
                data = b''
            now = time.monotonic_ns()
            for record in decoder.feed(data):
                if isinstance(record, protocol.HelloRequest):
                    os.write(self.master, protocol.encode(protocol.Hello(0, boot_count=1)))
                elif isinstance(record, protocol.SetDuty):
                    self.arrivals.setdefault(record.left, now)
                    last_duty_seq = record.seq
            if time.monotonic() >= next_telemetry:
                next_telemetry += 0.01
                os.write(self.master, protocol.encode(protocol.Telemetry(
                    seq & 0xFF, micros=(seq * 10000) & 0xFFFFFFFF,
                    last_duty_seq=last_duty_seq)))
                seq += 1
            time.sleep(0.0002)

    def stop(self):
        self._stop.set()
        self._thread.join(timeout=2)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--count', type=int, default=2000)
    parser.add_argument('--rate', type=float, default=100.0)
    parser.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', 77)),
                        help='ROS domain of the run (default: ROS_DOMAIN_ID, else 77)')
    args = parser.parse_args()
    firmware = FakeFirmware()
    context = init_context(None, domain_id=args.domain)
    executor = make_executor(context)
    bridge = SerialBridge(context=context, parameter_overrides=[
        Parameter('port', value=firmware.path)])
    driver = Node('driver', context=context)
    publisher = driver.create_publisher(Float64MultiArray, 'wheel_duty', 10)
    executor.add_node(bridge)
    executor.add_node(driver)
    deadline = time.monotonic() + 10
    while not bridge.link.connected and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
    published = {}
    next_publish = time.monotonic() + 0.5
    duty = 1
    while duty <= args.count:
        executor.spin_once(timeout_sec=0.0005)
        if time.monotonic() >= next_publish:
            next_publish += 1.0 / args.rate
            published[duty] = time.monotonic_ns()
            publisher.publish(Float64MultiArray(data=[duty / 10000.0, 0.0]))
            duty += 1
    end = time.monotonic() + 0.5
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)
    bridge.stop()
    firmware.stop()
    latencies = sorted((firmware.arrivals[k] - published[k]) * 1e-6 for k in published
                       if k in firmware.arrivals)
    p99 = latencies[int(0.99 * len(latencies)) - 1]
    print(f'wheel_duty publish -> SET_DUTY at the UART, {len(latencies)} of {len(published)} '
          f'at {args.rate:g} Hz: median {statistics.median(latencies):.2f} ms, '
          f'p95 {latencies[int(0.95 * len(latencies)) - 1]:.2f} ms, p99 {p99:.2f} ms, '
          f'max {latencies[-1]:.2f} ms')


if __name__ == '__main__':
    main()
