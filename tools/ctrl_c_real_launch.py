"""Ctrl-C of the real `ros2 launch wmr_control robot.launch.xml` beside two busy processes.

A maintainer's check by hand (CI has no `ros2` command: test_hil emulates launch instead).
The firmware runs in simavr; the launch drives the figure-eight; two processes spin beside
it; SIGINT goes to the launch's process group, as a terminal's Ctrl-C does. Each run passes
when the last duty the firmware read is a zero and that zero, not the watchdog, stopped the
motors (test_hil's own assertion).

    ROS2_TOOLS=/path/to/tools .venv/bin/python tools/ctrl_c_real_launch.py [RUNS]

``ROS2_TOOLS`` holds ``venv`` (ros2cli, launch and launch_ros built from their jazzy
sources, tf2_msgs as tools/build_tf2_msgs.sh builds it) and ``ws`` (this package built by
colcon). Exit 0 when every run passed.
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO / 'test'), str(REPO)]
os.environ.setdefault('WMR_TEST_TIER', 'full')     # firmware_helpers may build and run it

from firmware_helpers import Harness  # noqa: E402, I100
from test_hil import _assert_it_ends_on_a_zero_the_firmware_read  # noqa: E402, I100, I201


def one_run(tools: Path, domain: int) -> str:
    """Launch, drive, Ctrl-C; give what happened in one line (starting 'ok' when it passed)."""
    folder = Path(tempfile.mkdtemp(prefix='ctrl_c_'))
    harness = Harness(folder / 'link').start()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), RMW_IMPLEMENTATION='rmw_fastrtps_cpp',
               FASTDDS_BUILTIN_TRANSPORTS='UDPv4',
               PATH=f'{tools / "venv" / "bin"}:{os.environ["PATH"]}')
    install = tools / 'ws' / 'install'
    command = (f'source {install}/setup.bash && export AMENT_PREFIX_PATH='
               f'{install}/wmr_control:{tools / "venv"} && exec ros2 launch wmr_control '
               f'robot.launch.xml port:={harness.link}')
    log_path = folder / 'launch.log'
    busy = []
    with log_path.open('w') as log:
        launch = subprocess.Popen(['bash', '-c', command], env=env, stdout=log,
                                  stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 60.0
        while not any(abs(change.left) > 0.1 for change in harness.snapshot()[1]):
            if time.monotonic() > deadline or launch.poll() is not None:
                return f'the launch never drove the motors (log {log_path})'
            time.sleep(0.1)
        busy = [subprocess.Popen([sys.executable, '-c', 'while True: pass']) for _ in range(2)]
        time.sleep(2.0)
        os.killpg(launch.pid, signal.SIGINT)
        code = launch.wait(timeout=30)
    finally:
        for process in busy:
            process.kill()
            process.wait()
        if launch.poll() is None:
            os.killpg(launch.pid, signal.SIGKILL)
        harness.stop()
    try:
        _assert_it_ends_on_a_zero_the_firmware_read(harness)
    except AssertionError as error:
        return f'the firmware did not end on a read zero: {error!r} (log {log_path})'
    unconfirmed = 'did not confirm the zero duty' in log_path.read_text()
    verdict = 'ok' if code == 0 and not unconfirmed else 'failed'
    return (f'{verdict}: launch exit {code}, the zero read last and the motors stopped on it'
            f'{", the bridge saw no confirmation" if unconfirmed else ""}')


def main() -> int:
    """Run the check RUNS times (5 unless told); say each run and the count."""
    tools = Path(os.environ.get('ROS2_TOOLS', ''))
    if not (tools / 'ws' / 'install' / 'setup.bash').is_file():
        sys.stderr.write('ctrl_c_real_launch: set ROS2_TOOLS to a folder holding venv/ (the '
                         'ros2 tools) and ws/install/ (this package built by colcon)\n')
        return 2
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    passed = 0
    for run in range(runs):
        line = one_run(tools, 60 + run % 40)
        passed += line.startswith('ok')
        print(f'run {run + 1}: {line}', flush=True)
    print(f'{passed} of {runs} passed')
    return 0 if passed == runs else 1


if __name__ == '__main__':
    sys.exit(main())
