"""Building the firmware and running it in simavr under the project's harness.

The harness prints what it sees (docs in firmware/sim/harness.c): boots, the frames the host
sent, every change of the motor outputs, and profiling stats. ``Harness`` collects those
events on a thread, so a test can assert what the motors did, in simulated time.
"""

import contextlib
import fcntl
import math
import os
from pathlib import Path
import re
import signal
import subprocess
import threading
import time
from typing import Dict, Iterator, List, NamedTuple, Optional

from wmr_control.io import protocol

REPO = Path(__file__).resolve().parents[1]
FIRMWARE = REPO / 'firmware'
ELF = FIRMWARE / 'build' / 'wmr_firmware.elf'
HARNESS = FIRMWARE / 'build' / 'host' / 'wmr_harness'


@contextlib.contextmanager
def _held(name: str) -> Iterator[None]:
    """Hold a lock file of firmware/build across the test processes while the block runs."""
    (FIRMWARE / 'build').mkdir(exist_ok=True)
    with open(FIRMWARE / 'build' / name, 'w') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


def make_lock() -> 'contextlib.AbstractContextManager[None]':
    """Hold the firmware's build folder: one make at a time across the test processes.

    Two workers that start a firmware test together on a fresh clone would both build into
    firmware/build (one linked a core.a that the other had just removed).
    """
    return _held('.make.lock')


def refuse_in_the_quick_tier() -> None:
    """Fail a test that runs the firmware unmarked: the quick tier must not need it."""
    if os.environ.get('WMR_TEST_TIER') == 'quick':
        raise RuntimeError('this test builds or runs the firmware: mark it '
                           '@pytest.mark.firmware (setup.cfg) so the quick tier leaves it out')


def build(build_dir: Optional[Path] = None, **options: str) -> dict:
    """Make the firmware (and the harness); return {'flash': bytes, 'ram': bytes, 'elf': path}.

    ``options`` are make variables, e.g. DRIVER='TB6612', ENCODER='X4'.
    """
    refuse_in_the_quick_tier()
    command = ['make', '-C', str(FIRMWARE), 'all', 'sim']
    with make_lock():
        if build_dir is not None:
            command = ['make', '-C', str(FIRMWARE), f'BUILD={build_dir}', 'all']
            subprocess.run(['make', '-s', '-C', str(FIRMWARE), 'sim'], check=True, timeout=600,
                           capture_output=True)
        command += [f'{key}={value}' for key, value in options.items()]
        result = subprocess.run(command, capture_output=True, text=True, timeout=600)
    if result.returncode != 0:
        raise AssertionError(result.stdout[-3000:] + result.stderr[-3000:])
    sizes = dict(re.findall(r'^(flash|ram): (\d+) bytes', result.stdout, re.MULTILINE))
    elf = (Path(build_dir) if build_dir is not None else FIRMWARE / 'build') / 'wmr_firmware.elf'
    return {**{key: int(value) for key, value in sizes.items()}, 'elf': elf}


class Pwm(NamedTuple):
    """One change of the motor outputs, as the harness saw it."""

    sim_us: float
    wall_ns: int
    left: float
    right: float
    left_mode: str
    right_mode: str
    hz: float


class TruePose(NamedTuple):
    """The simulated robot's true state, which only the harness knows."""

    sim_us: float
    x: float
    y: float
    theta: float
    v: float
    w: float


class Received(NamedTuple):
    """One frame the host sent: when it was on the wire, and when the firmware took it."""

    sim_us: float                       # its delimiter's stop bit ended on the wire
    wall_ns: int
    record: Optional[protocol.Record]   # None if it does not decode
    taken_us: Optional[float] = None    # the firmware read the delimiter from UDR0 (None: never)


class Lag(NamedTuple):
    """A stretch in which simulated time fell behind the wall clock by more than 2 ms."""

    sim_us: float      # where it began
    wall_ns: int
    peak_us: float     # how far behind at most


def _board_priority() -> None:
    """In the harness's process before it runs: SCHED_FIFO 60 where permitted."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(BOARD_PRIORITY))
    except PermissionError:
        pass        # as a host without the permission runs it: shared with the host's load


#: The harness's SCHED_FIFO priority: above the host's loop (50).
BOARD_PRIORITY = 60


class Harness:
    """One simulated robot on a pty whose link path is ours alone."""

    def __init__(self, link: Path, elf: Path = ELF, driver: str = 'pwm_dir',
                 robot: Optional[Path] = None, eeprom: Optional[Path] = None,
                 fast: bool = False, pose_period_us: Optional[int] = None,
                 raised: bool = True):
        self.link = Path(link)
        # A board runs on its own silicon: the host's load never slows it. So the harness
        # asks for SCHED_FIFO 60, above the host's loop (50, wmr_control/ros/scheduling.py),
        # where permitted; never unpaced (it would keep a core).
        self.raised = raised and not fast
        self.pose_period_us = pose_period_us     # the true state this often (10 ms if None)
        self.fast = fast           # unpaced: as fast as simavr runs, not real time
        self.eeprom = eeprom       # an image file that survives the run (a power cycle)
        self.elf = Path(elf)
        self.driver = driver
        self.robot = robot
        self.poses: List[TruePose] = []
        self.sent: List[protocol.Record] = []    # what the firmware sent, decoded
        self.process = None
        self.boots: List[float] = []
        self.boot_wall_ns: List[int] = []
        self.clock_starts: List[float] = []    # sim_us where the firmware's micros() is 0
        self.pwm: List[Pwm] = []
        self.received: List[Received] = []
        self.stats: List[Dict[str, str]] = []
        self.lags: List[Lag] = []
        # The outputs' writes in order: ('ocr', 'A'|'B', sim_us) and ('dir', 'R', sim_us,
        # in1, in2) (the right motor's inputs only, see harness.c).
        self.writes: List[tuple] = []
        self._lock = threading.Lock()
        self._reader = None

    def start(self) -> 'Harness':
        """Start it and wait (bounded) for the link to appear."""
        refuse_in_the_quick_tier()
        command = [str(HARNESS), str(self.elf), str(self.link), '--driver', self.driver]
        if self.robot is not None:
            command += ['--robot', str(self.robot)]
        if self.eeprom is not None:
            command += ['--eeprom', str(self.eeprom)]
        if self.fast:
            command.append('--fast')
        if self.pose_period_us is not None:
            command += ['--pose-period-us', str(self.pose_period_us)]
        # Its events go to a file, not a pipe: a test process slow to read a pipe would stall
        # the harness on a full one, and the simulated board with it.
        self.events = self.link.with_name(self.link.name + '.events')
        with open(self.events, 'w') as events:
            self.process = subprocess.Popen(command, stdout=events, stderr=subprocess.PIPE,
                                            text=True, preexec_fn=_board_priority
                                            if self.raised else None)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        deadline = time.monotonic() + 10
        while not self.link.exists():
            if time.monotonic() > deadline or self.process.poll() is not None:
                raise AssertionError('the harness did not create its link')
            time.sleep(0.01)
        return self

    def _lines(self) -> Iterator[str]:
        """Follow the events file to the harness's exit, a whole line at a time."""
        with open(self.events) as events:
            partial = ''
            while True:
                exited = self.process.poll() is not None
                chunk = events.readline()
                if not chunk:
                    if exited:
                        return
                    time.sleep(0.005)
                    continue
                partial += chunk
                if partial.endswith('\n'):
                    yield partial
                    partial = ''

    def _read(self) -> None:
        for line in self._lines():
            kind, _, rest = line.strip().partition(' ')
            fields = rest.split()
            with self._lock:
                if kind == 'boot':
                    self.boots.append(float(fields[0]))
                    self.boot_wall_ns.append(int(fields[1]))
                elif kind == 'clock':
                    self.clock_starts.append(float(fields[0]))
                elif kind == 'pwm':
                    self.pwm.append(Pwm(float(fields[0]), int(fields[1]), float(fields[2]),
                                        float(fields[3]), fields[4], fields[5],
                                        float(fields[6])))
                elif kind == 'tx':
                    try:
                        self.sent.append(protocol.decode(bytes.fromhex(fields[1])))
                    except protocol.ProtocolError:
                        pass
                elif kind == 'pose':
                    self.poses.append(TruePose(*map(float, fields)))
                elif kind == 'rx':
                    try:
                        record = protocol.decode(bytes.fromhex(fields[3]))
                    except protocol.ProtocolError:
                        record = None
                    taken_us = None if fields[2] == '-' else float(fields[2])
                    self.received.append(Received(float(fields[0]), int(fields[1]), record,
                                                  taken_us))
                elif kind == 'ocr':
                    self.writes.append(('ocr', fields[0], float(fields[1])))
                elif kind == 'dir':
                    self.writes.append(('dir', fields[0], float(fields[1]), int(fields[2]),
                                        int(fields[3])))
                elif kind == 'lag':
                    self.lags.append(Lag(float(fields[0]), int(fields[1]), float(fields[2])))
                elif kind == 'stats':
                    values = dict(item.split('=', 1) for item in fields[1:])
                    values['sim_us'] = fields[0]
                    self.stats.append(values)

    def snapshot(self):
        """Give copies of (boots, pwm changes, received frames) so far."""
        with self._lock:
            return list(self.boots), list(self.pwm), list(self.received)

    def reset(self) -> None:
        """Reset the AVR from outside (as the reset button, or DTR, does)."""
        self.process.send_signal(signal.SIGUSR1)

    def profile(self, timeout_s: float = 5.0) -> Dict[str, str]:
        """Give the profiling counters since the last call (cycles, loop, vectors, stack)."""
        count = len(self.stats)
        self.process.send_signal(signal.SIGUSR2)
        deadline = time.monotonic() + timeout_s
        while len(self.stats) == count:
            if time.monotonic() > deadline:
                raise AssertionError('the harness gave no stats')
            time.sleep(0.01)
        return self.stats[-1]

    def kill(self) -> None:
        """SIGKILL, as if the board was unplugged."""
        self.process.send_signal(signal.SIGKILL)
        self.process.wait(timeout=10)
        if self.link.is_symlink():
            os.unlink(self.link)

    def stop(self) -> None:
        """SIGTERM and wait."""
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
        if self._reader is not None:
            self._reader.join(timeout=5)


#: A motion capture's frame as a user's is: its origin elsewhere, its axes turned (x, y, theta).
MOCAP_ORIGIN = (1.5, -2.0, 0.7)


@contextlib.contextmanager
def motion_capture(harness: 'Harness', domain: int, topic: str = 'mocap',
                   period_s: float = 0.02, origin=MOCAP_ORIGIN):
    """Publish the harness's true pose as PoseStamped on ``topic`` while the block runs.

    A motion capture for the tests: every pose event, looked for every ``period_s``, in the
    frame ``origin`` gives, stamped as a motion capture stamps its frames, at the time of
    the pose on the host's clock. The harness keeps simulated time with the wall clock from
    its power-on (its ``boot`` event: simulated and CLOCK_MONOTONIC time), so a pose's stamp
    is that start plus its simulated time, moved to the ROS clock. (An offset estimated from
    when the events arrive stamped every pose 0.8 to 2.7 ms late: the pose events come every
    10 ms, this thread looks every 20 ms, so the delay it saw rarely fell to zero. At the
    figure-eight's speed that read 0.14 mm of error the robot did not have.)
    """
    import rclpy.node
    from geometry_msgs.msg import PoseStamped
    from wmr_control.core.pose_fusion import compose
    from wmr_control.ros.runtime import init_context
    context = init_context(domain_id=domain)
    node = rclpy.node.Node('motion_capture', context=context)
    publisher = node.create_publisher(PoseStamped, topic, 100)
    stop = threading.Event()

    def publish():
        while not harness.boot_wall_ns and not stop.wait(0.005):
            pass
        if stop.is_set():
            return
        ros_minus_monotonic = node.get_clock().now().nanoseconds - time.monotonic_ns()
        offset = harness.boot_wall_ns[0] - int(harness.boots[0] * 1000) + ros_minus_monotonic
        sent = 0
        while not stop.is_set():
            count = len(harness.poses)
            for true in harness.poses[sent:count]:
                x, y, theta = compose(origin, (true.x, true.y, true.theta))
                msg = PoseStamped()
                stamp = int(true.sim_us * 1000) + offset
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10 ** 9)
                msg.header.frame_id = 'mocap'
                msg.pose.position.x, msg.pose.position.y = x, y
                msg.pose.orientation.z = math.sin(theta / 2.0)
                msg.pose.orientation.w = math.cos(theta / 2.0)
                publisher.publish(msg)
            sent = count
            stop.wait(period_s)
    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    try:
        yield publisher
    finally:
        stop.set()
        thread.join(timeout=10)
        node.destroy_node()
        context.try_shutdown()


def first_stop_after(pwm: List[Pwm], sim_us: float) -> Optional[Pwm]:
    """Give the first output change after ``sim_us`` with both motors at zero duty."""
    for change in pwm:
        if change.sim_us > sim_us and change.left == 0.0 and change.right == 0.0:
            return change
    return None


def write_robot(path: Path, robot, motor, start=(0.0, 0.0, 0.0), counts_per_rev: int = 3200,
                noise_rad: float = 0.0, seed: int = 0, truth=None):
    """Write a robot for the harness (--robot): RobotParams and MotorParams by ROS name.

    ``truth``: its true wheels (wmr_sim.plant.TrueGeometry), where they are not the nominal.
    """
    from wmr_control.ros.params import model_values
    lines = [f'{name} {value!r}' for name, value in model_values(robot, motor).items()]
    lines += [f'robot.coulomb_speed {robot.coulomb_speed_rad_s!r}',
              'start {!r} {!r} {!r}'.format(*map(float, start)),
              f'encoder.counts_per_rev {counts_per_rev}', f'encoder.noise {noise_rad!r}',
              f'encoder.seed {seed}']
    if truth is not None:
        lines += [f'truth.right_wheel_radius {truth.right_wheel_radius_m!r}',
                  f'truth.left_wheel_radius {truth.left_wheel_radius_m!r}',
                  f'truth.half_track {truth.half_track_m!r}']
    Path(path).write_text('\n'.join(lines) + '\n')
    return Path(path)


def drive_and_record(folder: Path, robot, motor, seconds: float = 30.0, seed: int = 3,
                     noise_rad: float = 0.0):
    """Drive a hidden robot (in simavr, on the project's plant) with random held duties.

    Over a raw link, with levels in [-0.7, 0.9] held 0.3 to 1 s per wheel, for ``seconds`` of
    the firmware's time. Gives (t [s] by the firmware's clock, right counts, left counts,
    right duty, left duty): each frame's duty is the mean over the interval ending at it.
    """
    import numpy as np
    import serial
    harness = Harness(Path(folder) / 'link', robot=write_robot(
        Path(folder) / 'robot.txt', robot, motor, noise_rad=noise_rad, seed=seed)).start()
    rng = np.random.default_rng(seed)
    telemetry = []
    try:
        port = serial.Serial(str(harness.link), 115200, timeout=0.01)
        decoder = protocol.FrameDecoder()
        port.write(protocol.encode(protocol.SetWatchdog(1, 1000)))
        sequence, level, until = 1, (0, 0), 0.0
        while not telemetry or telemetry[-1].micros - telemetry[0].micros < seconds * 1e6:
            if time.monotonic() > until:
                level = (int(rng.uniform(-0.7, 0.9) * 10000),
                         int(rng.uniform(-0.7, 0.9) * 10000))
                until = time.monotonic() + rng.uniform(0.3, 1.0)
            sequence += 1
            port.write(protocol.encode(protocol.SetDuty(sequence & 0xFF, *level)))
            deadline = time.monotonic() + 0.02
            while time.monotonic() < deadline:
                telemetry += [r for r in decoder.feed(port.read(512))
                              if isinstance(r, protocol.Telemetry)]
        port.close()
    finally:
        harness.stop()
    if not all((b.seq - a.seq) & 0xFF == 1 for a, b in zip(telemetry, telemetry[1:])):
        raise AssertionError('telemetry was lost')
    return (np.array([r.micros for r in telemetry], float) * 1e-6,
            np.array([r.right_count for r in telemetry]),
            np.array([r.left_count for r in telemetry]),
            np.array([r.right_duty for r in telemetry[1:]]) / protocol.DUTY_SCALE,
            np.array([r.left_duty for r in telemetry[1:]]) / protocol.DUTY_SCALE)
