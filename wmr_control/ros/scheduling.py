"""The control loop's share of the CPU: a real-time priority where the host permits one.

Like ros2_control's controller_manager, each process of the loop on a robot (serial_bridge,
dynamic_controller, kinematic_controller, trajectory_publisher, the tracker with backend
serial) asks at start for SCHED_FIFO at ``realtime_priority``; without permission for it, for
a nice of FALLBACK_NICE; without that, it runs as it is. It says in one line what it got.
Every thread of the process is raised (the middleware's receive threads too) and threads
started later inherit it. On simulated time nothing is raised: that clock waits for the loop.

Permission: root, CAP_SYS_NICE, or the user's limits (/etc/security/limits.conf:
``@realtime - rtprio 60`` and ``@realtime - nice -10``, the user in group realtime).
docs/INTERFACES.md says what a busy host does to a loop without it.
"""

from dataclasses import dataclass
import os
from typing import List, Optional, Sequence

from rclpy.node import Node

from wmr_control.ros import params as ros_params

REALTIME_PRIORITY = ros_params.Spec(
    'realtime_priority', 50, 'SCHED_FIFO priority this process asks for on real time (1-99; '
    '0: none); without permission a nice of -10, else none; nothing on simulated time', 0, 99,
    read_only=True)
#: The nice value asked for when SCHED_FIFO is not permitted.
FALLBACK_NICE = -10
POLICIES = ('fifo', 'nice', 'normal')
HOW_TO_GRANT = ('run as root, give CAP_SYS_NICE, or allow rtprio and nice in '
                '/etc/security/limits.conf (docs/INTERFACES.md, "CPU priority")')


@dataclass(frozen=True)
class Scheduling:
    """What a process got: ``policy`` (POLICIES), its ``value`` (the FIFO priority or the nice).

    ``threads``: how many of its threads were raised; ``why``: for 'normal', why not.
    """

    policy: str
    value: int
    threads: int
    why: str = ''

    @property
    def message(self) -> str:
        """One line: what the loop's threads run at, and for 'normal' why and what to do."""
        if self.policy == 'fifo':
            return f'CPU priority: SCHED_FIFO {self.value} ({self.threads} threads)'
        if self.policy == 'nice':
            return (f'CPU priority: nice {self.value} ({self.threads} threads; SCHED_FIFO '
                    'not permitted)')
        return f'CPU priority: normal ({self.why})'


def _thread_ids() -> List[int]:
    try:
        return sorted(int(name) for name in os.listdir('/proc/self/task'))
    except OSError:
        return [0]       # not Linux: the calling thread only


def _set_each(setter, thread_ids: List[int]) -> int:
    """Apply ``setter(tid)`` to each thread; give how many it reached (one ended: skipped)."""
    reached = 0
    for tid in thread_ids:
        try:
            setter(tid)
            reached += 1
        except ProcessLookupError:
            continue
    return reached


def raise_priority(fifo_priority: int, nice: int = FALLBACK_NICE, system=os,
                   thread_ids: Optional[Sequence[int]] = None) -> Scheduling:
    """Raise every thread of this process: SCHED_FIFO, else ``nice``, else nothing.

    ``fifo_priority`` 0 asks for nothing. Permission is the process's: one refusal is all
    of them. ``system`` (the os module) and ``thread_ids`` (this process's) are for tests.
    """
    if fifo_priority <= 0:
        return Scheduling('normal', 0, 0, 'realtime_priority is 0')
    if not hasattr(system, 'sched_setscheduler'):
        return Scheduling('normal', 0, 0, 'this system has no SCHED_FIFO')
    tids = list(_thread_ids() if thread_ids is None else thread_ids)
    try:
        reached = _set_each(lambda tid: system.sched_setscheduler(
            tid, system.SCHED_FIFO, system.sched_param(fifo_priority)), tids)
        return Scheduling('fifo', fifo_priority, reached)
    except PermissionError:
        pass
    try:
        reached = _set_each(lambda tid: system.setpriority(system.PRIO_PROCESS, tid, nice),
                            tids)
        return Scheduling('nice', nice, reached)
    except PermissionError:
        return Scheduling('normal', 0, 0, f'no permission for SCHED_FIFO or nice {nice}: '
                          f'{HOW_TO_GRANT}; on a busy host the loop may fall behind')


def claim(node: Node, on_real_time: bool = True) -> Scheduling:
    """Raise this process as ``node``'s realtime_priority asks; log what it got.

    Nothing is raised on simulated time (use_sim_time) or when ``on_real_time`` is False.
    """
    simulated = node.get_parameter('use_sim_time').value or not on_real_time
    got = Scheduling('normal', 0, 0, 'simulated time') if simulated else raise_priority(
        int(node.get_parameter(REALTIME_PRIORITY.name).value))
    if got.policy == 'normal' and got.why.startswith('no permission'):
        node.get_logger().warning(got.message)
    else:
        node.get_logger().info(got.message)
    return got
