"""Running nodes: one executor, clean shutdown, and a stop hook that zeroes the motors.

rclpy's own SIGINT handler shuts the context down before user code runs, after which nothing
can be published. So ``spin_nodes`` installs its own SIGINT/SIGTERM handlers that only ask
the loop to stop; the loop then calls each node's ``stop()`` (zero commands), gives the
messages a moment to leave, and only then destroys the nodes and shuts the context down.
"""

from contextlib import contextmanager
import faulthandler
import os
import signal
import sys
import threading
import time
from typing import Callable, Iterable, Iterator, List, Optional, Sequence

from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.executors import (ExternalShutdownException, ShutdownException,
                             SingleThreadedExecutor, TimeoutException)
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from wmr_control.errors import InvalidParameterError, WmrError
from wmr_control.ros import params as ros_params, scheduling
from wmr_control.ros.convert import odometry_transform


def lean_publisher(node: Node, msg_type, topic: str, qos):
    """Create a publisher without rclpy's default QoS-event handlers.

    Each default handler is one more entry in the executor's wait set, which is rebuilt on
    every spin; on the per-step topics they cost about a third of the pipeline's CPU time
    (docs/BENCHMARKS.md). A QoS mismatch is still reported by the peer on the other end.
    """
    return node.create_publisher(msg_type, topic, qos, event_callbacks=PublisherEventCallbacks(
        use_default_callbacks=False))


def lean_subscription(node: Node, msg_type, topic: str, callback, qos, raw: bool = False):
    """Create a subscription without the default QoS-event handlers (see lean_publisher).

    ``raw=True`` hands the callback the serialized bytes (and a MessageInfo if it takes two
    arguments), with no deserialisation.
    """
    return node.create_subscription(msg_type, topic, callback, qos, raw=raw,
                                    event_callbacks=SubscriptionEventCallbacks(
                                        use_default_callbacks=False))


#: What a late joiner must still get (a robot description, a path): the last one, kept.
LATCHED_QOS = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         reliability=ReliabilityPolicy.RELIABLE)
#: /tf as tf2_ros's TransformBroadcaster offers it (reliable, volatile, 100 deep).
TF_QOS = QoSProfile(depth=100, durability=DurabilityPolicy.VOLATILE,
                    reliability=ReliabilityPolicy.RELIABLE)


class OdometryOutputs:
    """What a robot node publishes besides odom: /tf (odom -> base_link) and its description.

    Like diff_drive_controller's ``enable_odom_tf``: the odometry's pose goes on ``/tf`` at the
    odometry's stamp, so RViz, Nav2, slam_toolbox and robot_localization can use the robot;
    ``robot_description`` (std_msgs/String, latched) is the URDF drawn to the robot's
    parameters, whose wheel joints are those of ``joint_states``.
    """

    def __init__(self, node: Node, publish_tf: bool, urdf: str):
        self._tf = lean_publisher(node, TFMessage, '/tf', TF_QOS) if publish_tf else None
        self._description = lean_publisher(node, String, 'robot_description', LATCHED_QOS)
        self._description.publish(String(data=urdf))

    def publish(self, odometry: Odometry) -> None:
        """Publish the transform of this odometry message (if /tf is on)."""
        if self._tf is not None:
            self._tf.publish(TFMessage(transforms=[odometry_transform(odometry)]))


class FollowingSubscription:
    """A topic read as whichever of several message types its publishers use.

    One node cannot read two types on one topic (rcl refuses a second subscription of
    another type), and DDS never matches a reader with a writer of another type, so a reader
    of the wrong type would hear nothing without a word. This one looks at the graph every
    ``check_period_s`` and subscribes to the type the publishers have (the first of
    ``types`` that they use when there are several: the others are named in a warning).
    The callback gets whichever message. ``types``: in order of preference; ``first`` the
    one to read until publishers appear.
    """

    def __init__(self, node: Node, topic: str, types: Sequence[type], callback, qos,
                 first: Optional[type] = None, check_period_s: float = 0.25):
        self._node = node
        self._callback = callback
        self._qos = qos
        self._warned_mixed = False
        self.types = {_type_name(msg_type): msg_type for msg_type in types}
        self.msg_type = first or types[0]
        self._subscription = lean_subscription(node, self.msg_type, topic, callback, qos)
        self.topic = self._subscription.topic_name
        self._timer = node.create_timer(check_period_s, self.graph_callback,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))

    def graph_callback(self) -> None:
        """Follow the publishers' type (a switch takes two ticks: rcl frees the old first)."""
        if self._subscription is None:
            try:
                self._subscription = lean_subscription(self._node, self.msg_type, self.topic,
                                                       self._callback, self._qos)
            except RCLError:
                return    # the old reader is not released yet: next tick
            self._node.get_logger().info(f'{self.topic}: reading {self.msg_type.__name__}, '
                                         'the type its publishers have')
            return
        used = {info.topic_type for info in self._node.get_publishers_info_by_topic(self.topic)
                if info.topic_type in self.types}
        if not used:
            return
        wanted = next(msg_type for name, msg_type in self.types.items() if name in used)
        if len(used) > 1 and not self._warned_mixed:
            self._warned_mixed = True
            others = sorted(self.types[name].__name__ for name in used
                            if self.types[name] is not wanted)
            self._node.get_logger().warning(
                f'{self.topic} has publishers of both {" and ".join(others)} and '
                f'{wanted.__name__}: reading {wanted.__name__}, the {", ".join(others)} ones '
                'are not heard (give each publisher a topic of its own)')
        if wanted is not self.msg_type:
            self._node.destroy_subscription(self._subscription)
            self._subscription = None
            self.msg_type = wanted

    def matched(self) -> bool:
        """Tell whether a publisher is heard: one of the type this reads (the others never are)."""
        return self._subscription is not None and self._subscription.get_publisher_count() > 0


def _type_name(msg_type: type) -> str:
    """Give a message class's ROS name, e.g. geometry_msgs/msg/Twist."""
    return f'{msg_type.__module__.split(".")[0]}/msg/{msg_type.__name__}'


class TwistSubscription(FollowingSubscription):
    """``cmd_vel`` as either geometry_msgs/Twist or TwistStamped: the type its publishers use.

    TwistStamped, Jazzy's convention, when there are both (teleop_twist_keyboard publishes
    Twist, Nav2 TwistStamped).
    """

    def __init__(self, node: Node, topic: str, callback, qos, stamped: bool = True,
                 check_period_s: float = 0.25):
        super().__init__(node, topic, (TwistStamped, Twist), callback, qos,
                         first=TwistStamped if stamped else Twist,
                         check_period_s=check_period_s)


EXECUTORS = ('events', 'single')


def make_executor(context: Context):
    """Give the executor every node of this package spins on.

    ``WMR_EXECUTOR=events`` (the default): rclpy's EventsExecutor, driven by spin_once. Its
    spin() is not used: in this rclpy build it busy-loops and ignores shutdown. Measured on the
    tracker at 100 Hz real time (docs/BENCHMARKS.md) it halves the CPU of the
    SingleThreadedExecutor, which rebuilds its wait set of every service, timer and
    subscription on each wake. ``WMR_EXECUTOR=single`` selects the SingleThreadedExecutor.
    """
    choice = os.environ.get('WMR_EXECUTOR', 'events')
    if choice not in EXECUTORS:
        raise InvalidParameterError(
            f'WMR_EXECUTOR must be one of {", ".join(EXECUTORS)}, got {choice!r}')
    if choice == 'events':
        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def init_context(args: Optional[Sequence[str]] = None,
                 domain_id: Optional[int] = None) -> Context:
    """Give a fresh context with rclpy's signal handlers off (spin_nodes installs its own).

    Raises InvalidParameterError when rcl refuses the arguments (an unreadable params file).
    """
    context = Context()
    try:
        rclpy.init(args=args, context=context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
    except RCLError as error:
        # rcl's text: 'failed to initialize rcl: <why>, at <file>:<line>' and more lines.
        why = str(error).split('failed to initialize rcl: ', 1)[-1].splitlines()[0]
        raise InvalidParameterError(why.split(', at /', 1)[0]) from None
    return context


def start_error_message(error: Exception) -> str:
    """Give one line for a refused start: ours, or rclpy's range or type refusal."""
    message = str(error)
    if 'Reason: ' in message:    # rclpy's: 'Invalid ... Reason: <name, range, value>: name'
        message = message.split('Reason: ', 1)[1].rsplit(': ', 1)[0]
    elif isinstance(error, ParameterException):  # 'Trying to set ... expecting ...: name'
        message = message.rsplit(': ', 1)[0]
    return message


class StopRequest:
    """Set by SIGINT/SIGTERM (or by a node) to end the spin loop."""

    def __init__(self):
        self.event = threading.Event()
        self.reason = ''

    def set(self, reason: str) -> None:
        """Ask the loop to stop, remembering why (the first reason wins)."""
        if not self.event.is_set():
            self.reason = reason
            self.event.set()

    def __bool__(self) -> bool:
        return self.event.is_set()


#: From a stop request to the end of the shutdown at most [s]; then every thread's traceback
#: goes to stderr and the process exits 1. (Seen about once in 250 runs under load: a node
#: process stuck in destroy_node, in rcl_node_fini, holding the GIL.)
SHUTDOWN_TIMEOUT_S = 15.0


def _arm_shutdown_watchdog() -> None:
    faulthandler.dump_traceback_later(SHUTDOWN_TIMEOUT_S, exit=True)


@contextmanager
def signals_stop(stop: StopRequest) -> Iterator[StopRequest]:
    """Within the block, SIGINT and SIGTERM set ``stop``; the earlier handlers come back after.

    Entered before the nodes are built, so that a signal during their start is a stop
    request too: Python's KeyboardInterrupt, raised inside an rclpy call there, can be
    swallowed and the process never ends (seen: a viewer signalled as its port opened).
    """
    def handler(signum, _frame):
        if not stop:
            _arm_shutdown_watchdog()     # also if the loop itself never comes back
        stop.set(signal.Signals(signum).name)
    previous = {signum: signal.signal(signum, handler)
                for signum in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for signum, earlier in previous.items():
            signal.signal(signum, earlier)


def spin_nodes(context: Context, nodes: Iterable[Node], stop: Optional[StopRequest] = None,
               until: Optional[Callable[[], bool]] = None, flush_s: float = 0.3,
               executor=None, background: Sequence['BackgroundSpinner'] = ()) -> StopRequest:
    """Spin ``nodes`` on one executor (make_executor) until a signal, ``stop`` or ``until()``.

    A caller that gives its own ``stop`` has the signals set it already (``signals_stop``,
    entered before its nodes were built); without one, spin_nodes makes one and does so.
    Then each node with a ``stop()`` method is stopped (it publishes its zero command), the
    executor runs ``flush_s`` seconds more so those messages are delivered, and everything
    is destroyed. Returns the StopRequest (its ``reason`` says why it ended). Nodes spun by
    ``background`` spinners (their own executor and thread) are stopped after the flush, then
    finalized like the others once their thread has ended.
    """
    if stop is None:
        with signals_stop(StopRequest()) as own:
            return spin_nodes(context, nodes, own, until, flush_s, executor, background)
    node_list: List[Node] = list(nodes)
    executor = make_executor(context) if executor is None else executor
    for node in node_list:
        executor.add_node(node)
    try:
        while not stop and context.ok():
            executor.spin_once(timeout_sec=0.05)
            if until is not None and until():
                stop.set('done')
    except (KeyboardInterrupt, ExternalShutdownException):
        stop.set('interrupted')
    finally:
        _arm_shutdown_watchdog()
        for node in node_list:
            stopper = getattr(node, 'stop', None)
            if stopper is not None and context.ok():
                stopper()
        deadline = time.monotonic() + flush_s
        while context.ok() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
        ended = [spinner.node for spinner in background if spinner.stop()]
        for spinner in background:
            if spinner.node not in ended:
                spinner.node.get_logger().error('still inside a callback: not finalized')
        for node in node_list + ended:
            # After the last messages are out: e.g. the recorder closes its bag here.
            finalizer = getattr(node, 'finalize', None)
            if finalizer is not None:
                finalizer()
        executor.shutdown(timeout_sec=1.0)
        for node in node_list + ended:
            node.destroy_node()
        if context.ok():
            rclpy.shutdown(context=context)
        faulthandler.cancel_dump_traceback_later()
    return stop


class BackgroundSpinner:
    """Spin one node on its own SingleThreadedExecutor in a thread of its own.

    For the recorder: it needs MessageInfo callbacks (the EventsExecutor cannot deliver them)
    and its file writes should never hold up the control loop.
    """

    def __init__(self, context: Context, node: Node, batch_s: float = 0.0):
        self.node = node
        # With batch_s > 0 the thread sleeps that long between rounds and then takes
        # everything that is ready in one pass: one wait-set rebuild per round instead of one
        # per message (the queue depth must hold batch_s worth of messages).
        self.batch_s = batch_s
        self._executor = SingleThreadedExecutor(context=context)
        self._executor.add_node(node)
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f'spin-{node.get_name()}',
                                        daemon=True)

    def start(self) -> 'BackgroundSpinner':
        """Start spinning."""
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            while not self._done.is_set() and self._executor.context.ok():
                if self.batch_s:
                    self._drain()
                    self._done.wait(self.batch_s)
                else:
                    self._executor.spin_once(timeout_sec=0.05)
        except (KeyboardInterrupt, ExternalShutdownException, ShutdownException):
            pass

    def _drain(self) -> None:
        """Run every callback that is ready, until a wait that does not block finds none."""
        while not self._done.is_set():
            try:
                handler, _, _ = self._executor.wait_for_ready_callbacks(timeout_sec=0.0)
            except TimeoutException:
                return
            handler()
            if handler.exception() is not None:
                raise handler.exception()

    def stop(self, timeout_s: Optional[float] = None) -> bool:
        """Stop spinning and wait for the thread: tell whether it ended within ``timeout_s``.

        By default the wait is SHUTDOWN_TIMEOUT_S, as long as the shutdown watchdog gives the
        process: a thread still inside a callback (the recorder writing a backlog on a busy
        host) is waited for, never raced by its node's finalize (a bag was once closed under
        a write, its summary unreadable). A thread that has not ended is left running.
        """
        self._done.set()
        self._thread.join(timeout=SHUTDOWN_TIMEOUT_S if timeout_s is None else timeout_s)
        if self._thread.is_alive():
            return False
        self._executor.shutdown(timeout_sec=1.0)
        return True


def run_node(node_class, args: Optional[Sequence[str]] = None) -> int:
    """Entry point body for a single-node executable: build, spin, stop cleanly."""
    try:
        context = init_context(args)
    except WmrError as error:
        sys.stderr.write(f'{node_class.__name__}: error: {error}\n')
        return 2
    with signals_stop(StopRequest()) as stop:    # a signal while the node starts stops it
        try:
            node = node_class(context=context)
        except (WmrError, ParameterException) as error:
            # A bad parameter at start (ours, or one rclpy refused against its declared
            # range or type): say which and why in one line, and exit non-zero.
            sys.stderr.write(f'{node_class.__name__}: error: {start_error_message(error)}\n')
            rclpy.shutdown(context=context)
            return 2
        except Exception:
            rclpy.shutdown(context=context)
            raise
        ros_params.warn_about_typos(node)
        if node.has_parameter(scheduling.REALTIME_PRIORITY.name):
            scheduling.claim(node)        # a node of the loop: the CPU when the host is busy
        spin_nodes(context, [node], stop=stop)
    return 0
