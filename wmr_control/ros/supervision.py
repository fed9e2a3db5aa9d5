"""A latched fault on a node that drives motors: its latch, service and words.

serial_bridge and sim_plant each feed their core/supervisor.FeedbackSupervisor what the
wheels did, dynamic_controller its core/lateness.LatenessGuard how late its commands left,
and each stops its motors on a fault; this holds what they share: the log line that names
the fault and the fix, the ``~/clear_fault`` service (std_srvs/Trigger) that is the
deliberate act to drive again, and the /diagnostics status of it.
"""

from typing import Callable, Optional, Sequence, Union

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from std_srvs.srv import Trigger

from wmr_control.core.lateness import LatenessFault, LatenessGuard
from wmr_control.core.supervisor import FeedbackSupervisor, WheelFault

Fault = Union[WheelFault, LatenessFault]


class FaultLatch:
    """A node's supervisor and what it says; ``on_change()`` is called at a fault and a clear.

    ``ok``: the /diagnostics message while no fault stands.
    """

    def __init__(self, node: Node, supervisor: Optional[Union[FeedbackSupervisor,
                                                              LatenessGuard]],
                 on_change: Callable[[], None], ok: str = 'feedback as the model says'):
        self.node = node
        self.supervisor = supervisor
        self.on_change = on_change
        self.ok = ok
        self.held = 0                  # commands held back while a fault stands
        node.create_service(Trigger, '~/clear_fault', self.clear_fault_callback)

    @property
    def fault(self) -> Optional[Fault]:
        """The fault that holds the motors at zero, if any."""
        return None if self.supervisor is None else self.supervisor.fault

    def update(self, t_s: float, duties: Sequence[float], angles_rad: Sequence[float],
               battery_V: Optional[float] = None) -> Optional[WheelFault]:
        """Give one sample to the supervisor; on a new fault say so and call ``on_change``."""
        if self.supervisor is None:
            return None
        return self.report(self.supervisor.update(t_s, duties, angles_rad, battery_V))

    def report(self, found: Optional[Fault]) -> Optional[Fault]:
        """Say a fault the supervisor has just found, and call ``on_change``; give it back."""
        if found is not None:
            self.node.get_logger().error(
                f'motors stopped: {found.message}; once fixed, call '
                f'{self.node.get_fully_qualified_name()}/clear_fault')
            self.on_change()
        return found

    def rebase(self) -> None:
        """Make the next sample a first (a new connection, a reset): no step to judge."""
        if self.supervisor is not None:
            self.supervisor.rebase()

    def hold(self) -> bool:
        """Whether a command must be held back now (counted)."""
        if self.fault is None:
            return False
        self.held += 1
        return True

    def status(self, name: str, hardware_id: str = '') -> DiagnosticStatus:
        """Give the supervisor's /diagnostics status: ERROR while a fault stands."""
        status = DiagnosticStatus(name=name, hardware_id=hardware_id)
        if self.fault is not None:
            status.level = DiagnosticStatus.ERROR
            status.message = f'motors stopped: {self.fault.message}; then call clear_fault'
        elif self.supervisor is None:
            status.level, status.message = DiagnosticStatus.OK, 'supervisor off'
        else:
            status.level, status.message = DiagnosticStatus.OK, self.ok
        return status

    def clear_fault_callback(self, request, response):
        """~/clear_fault: a deliberate act lets commands reach the motors again."""
        fault = self.fault
        if fault is None:
            response.success, response.message = True, 'no fault'
            return response
        self.supervisor.clear()
        self.node.get_logger().warning(f'fault cleared by clear_fault: {fault.message}')
        response.success, response.message = True, f'cleared: {fault.message}'
        self.on_change()
        return response
