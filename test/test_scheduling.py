"""The loop's CPU priority (issue 35): SCHED_FIFO where permitted, else nice -10, else none.

Each case runs in a process of its own (a raised pytest worker would outrank the rest of the
suite). The permission is taken away as a user's robot computer lacks it: setpriv drops
CAP_SYS_NICE from the bounding set. What limits.conf grants a user (an rtprio, a nice) is a
stand-in os module: root here cannot raise its own limits (no CAP_SYS_RESOURCE).
"""

import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import pytest

REPO = Path(__file__).resolve().parents[1]
if os.geteuid() != 0:
    pytest.skip('these cases take permissions away, which needs root to start from',
                allow_module_level=True)

# Two threads before the raise and one after: every thread must run as the process got.
PROBE = """
import json, os, sys, threading
from wmr_control.ros.scheduling import raise_priority
stop = threading.Event()
for _ in range(2):
    threading.Thread(target=stop.wait, daemon=True).start()
got = raise_priority(int(sys.argv[1]))
threading.Thread(target=stop.wait, daemon=True).start()
threads = [(os.sched_getscheduler(int(tid)), os.getpriority(os.PRIO_PROCESS, int(tid)),
            os.sched_getparam(int(tid)).sched_priority) for tid in os.listdir('/proc/self/task')]
print(json.dumps({'got': [got.policy, got.value, got.threads, got.why],
                  'message': got.message, 'threads': threads}))
"""


def _probe(priority, drop=True):
    command = [sys.executable, '-c', PROBE, str(priority)]
    if drop:
        command = ['setpriv', '--bounding-set=-sys_nice'] + command
    result = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def test_with_the_permission_every_thread_runs_sched_fifo_and_so_do_later_ones():
    probe = _probe(50, drop=False)
    policy, value, raised, _ = probe['got']
    assert (policy, value) == ('fifo', 50)
    assert raised == len(probe['threads']) - 1 >= 3      # all but the one started after
    assert probe['message'] == f'CPU priority: SCHED_FIFO 50 ({raised} threads)'
    assert all(policy == os.SCHED_FIFO and priority == 50
               for policy, _, priority in probe['threads'])


def test_without_any_permission_it_runs_as_it_is_and_says_how_to_grant_it():
    probe = _probe(50)
    assert probe['got'][:2] == ['normal', 0]
    assert probe['message'].startswith('CPU priority: normal (no permission for SCHED_FIFO '
                                       'or nice -10')
    assert 'limits.conf' in probe['message'] and 'busy host' in probe['message']
    assert all(policy == os.SCHED_OTHER and nice == 0 for policy, nice, _ in probe['threads'])


def test_priority_0_asks_for_nothing():
    probe = _probe(0, drop=False)
    assert probe['got'][:2] == ['normal', 0]
    assert probe['message'] == 'CPU priority: normal (realtime_priority is 0)'
    assert all(policy == os.SCHED_OTHER for policy, _, _ in probe['threads'])


class _Host:
    """An os module whose permissions a test sets: what limits.conf grants a user.

    (Here root cannot raise its own rtprio and nice limits to grant them: no
    CAP_SYS_RESOURCE.) It records what each thread was given.
    """

    SCHED_FIFO, PRIO_PROCESS = os.SCHED_FIFO, os.PRIO_PROCESS
    sched_param = os.sched_param

    def __init__(self, rtprio, lowest_nice, ended=()):
        self.rtprio, self.lowest_nice, self.ended = rtprio, lowest_nice, set(ended)
        self.given = {}

    def sched_setscheduler(self, tid, policy, param):
        if param.sched_priority > self.rtprio:
            raise PermissionError(1, 'Operation not permitted')
        if tid in self.ended:
            raise ProcessLookupError(3, 'No such process')
        self.given[tid] = ('fifo', param.sched_priority)

    def setpriority(self, which, tid, nice):
        if nice < self.lowest_nice:
            raise PermissionError(13, 'Permission denied')
        if tid in self.ended:
            raise ProcessLookupError(3, 'No such process')
        self.given[tid] = ('nice', nice)


@pytest.mark.parametrize('rtprio, lowest_nice, expected', [
    (60, 0, ('fifo', 50)),        # `@realtime - rtprio 60`
    (49, -10, ('nice', -10)),     # rtprio below what is asked, `@realtime - nice -10`
    (0, -5, ('normal', 0)),       # a nice of -5 is not the -10 asked for
])
def test_what_a_users_limits_grant_is_taken_in_order(rtprio, lowest_nice, expected):
    from wmr_control.ros.scheduling import raise_priority
    host = _Host(rtprio, lowest_nice, ended=[13])
    got = raise_priority(50, system=host, thread_ids=[11, 12, 13])
    assert (got.policy, got.value) == expected
    if expected[0] == 'normal':
        assert host.given == {} and got.threads == 0
    else:   # every thread, a thread that ended meanwhile skipped
        assert host.given == {11: expected, 12: expected} and got.threads == 2


def _node_scheduling(executable, extra, ros_domain, tmp_path, prefix=()):
    """Start a node of the loop; give (the CPU-priority line it logged, its threads' policies).

    ``prefix``: what the node is started under (setpriv, to take the permission away).
    """
    log = tmp_path / f'{executable}.log'
    with log.open('w') as out:
        process = subprocess.Popen(
            list(prefix) + [sys.executable, '-m', executable, '--ros-args'] + extra, cwd=REPO,
            stdout=out, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 30.0
        while 'CPU priority:' not in log.read_text():
            assert process.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.05)
        policies = set()
        for tid in os.listdir(f'/proc/{process.pid}/task'):
            try:
                policies.add(os.sched_getscheduler(int(tid)))
            except ProcessLookupError:
                continue
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=15) == 0, log.read_text()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    line = next(text for text in log.read_text().splitlines() if 'CPU priority:' in text)
    return line, policies


@pytest.mark.parametrize('executable, extra', [
    ('wmr_control.nodes.serial_bridge', ['-p', 'port:=/nonexistent/tty']),
    ('wmr_control.nodes.dynamic_controller', []),
    ('wmr_control.nodes.kinematic_controller', []),
    ('wmr_control.nodes.trajectory_publisher', []),
])
def test_each_node_of_the_loop_raises_itself_on_real_time_and_says_so(
        executable, extra, ros_domain, tmp_path):
    line, policies = _node_scheduling(executable, extra, ros_domain, tmp_path)
    assert 'INFO' in line and 'CPU priority: SCHED_FIFO 50 (' in line
    assert policies == {os.SCHED_FIFO}
    line, policies = _node_scheduling(executable, extra + ['-p', 'realtime_priority:=20'],
                                      ros_domain, tmp_path)
    assert 'CPU priority: SCHED_FIFO 20 (' in line


@pytest.mark.parametrize('setting, why', [('use_sim_time:=true', 'simulated time'),
                                          ('realtime_priority:=0', 'realtime_priority is 0')])
def test_on_simulated_time_or_when_told_not_to_nothing_is_raised(setting, why, ros_domain,
                                                                 tmp_path):
    line, policies = _node_scheduling('wmr_control.nodes.dynamic_controller',
                                      ['-p', setting], ros_domain, tmp_path)
    assert f'CPU priority: normal ({why})' in line
    assert policies == {os.SCHED_OTHER}


def test_a_node_without_the_permission_warns_and_runs(ros_domain, tmp_path):
    line, policies = _node_scheduling('wmr_control.nodes.serial_bridge',
                                      ['-p', 'port:=/nonexistent/tty'], ros_domain, tmp_path,
                                      prefix=['setpriv', '--bounding-set=-sys_nice'])
    assert 'WARN' in line and 'CPU priority: normal (no permission' in line
    assert policies == {os.SCHED_OTHER}
