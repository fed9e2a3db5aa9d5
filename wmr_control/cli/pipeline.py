"""The tracker's pipeline: its nodes, built from the tracker's parameters, and their checks.

``Pipeline.build`` creates trajectory_publisher, kinematic_controller, dynamic_controller
(configurations b, c, d), the back end (sim_plant or serial_bridge) and, when asked, the
recorder and the viewer, in one context. Each node gets the params file's ``/**`` keys, then
its own section, then the tracker's values for it; a key that no node of the run declares is
refused (``check_sections``, ``check_overrides``), since rclpy would ignore it silently.
The run itself (when to start and stop, what was heard, the metrics) is the tracker's
(cli/tracker.py).
"""

import difflib
import math
from pathlib import Path
from typing import Any, Dict, Iterable, List, Optional

from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
import yaml

from wmr_control.core.robot import offset_pose
from wmr_control.core.trajectories import Trajectory
from wmr_control.errors import InvalidParameterError
from wmr_control.nodes.dynamic_controller import DynamicController
from wmr_control.nodes.kinematic_controller import KinematicController
from wmr_control.nodes.recorder import Recorder
from wmr_control.nodes.serial_bridge import SerialBridge
from wmr_control.nodes.trajectory_publisher import TrajectoryPublisher
from wmr_control.ros import params as ros_params
from wmr_sim.sim_plant import SimPlant, SPECS as SIM_PLANT_SPECS


def load_params_file(path: str) -> Dict[str, Dict[str, Any]]:
    """Node name -> {dotted parameter name: value} from a ros__parameters YAML file."""
    try:
        document = yaml.safe_load(Path(path).read_text(encoding='utf-8'))
    except OSError as error:
        raise InvalidParameterError(f'params_file {path}: {error.strerror}') from None
    except yaml.YAMLError as error:
        raise InvalidParameterError(f'params_file {path} is not valid YAML: {error}') from None
    if not isinstance(document, dict):
        raise InvalidParameterError(f'params_file {path}: expected a mapping of node names to '
                                    '{ros__parameters: ...}')
    result = {}
    for node_name, section in document.items():
        if not isinstance(section, dict) or 'ros__parameters' not in section:
            raise InvalidParameterError(f'params_file {path}: section {node_name!r} has no '
                                        'ros__parameters')
        result[section_name(str(node_name))] = _flatten(section['ros__parameters'])
    return result


def section_name(key: str) -> str:
    """Give the node a params-file section is for: '**' for /**, else the node's name.

    rcl reads ``name``, ``/name`` and the namespace-proof ``/**/name`` alike for a node of
    that name in the root namespace.
    """
    key = key.lstrip('/')
    return key if key == '**' else key[3:] if key.startswith('**/') else key


def _flatten(tree: Dict[str, Any], prefix: str = '') -> Dict[str, Any]:
    flat = {}
    for key, value in (tree or {}).items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            flat.update(_flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


def not_declared(name: str, known: List[str], where: str) -> str:
    """Say that ``name`` is no parameter of ``where``, with the closest known one."""
    close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
    hint = f"; did you mean '{close[0]}'?" if close else ''
    return f"'{name}' is not a parameter of {where}{hint}"


def check_overrides(nodes: List[Node]) -> None:
    """Refuse overrides that no node of the run declares: typos in -p or --params-file.

    ``--ros-args -p NAME:=VALUE`` and ``--ros-args --params-file FILE`` reach every node
    of this process (the /** keys) or the node their section names; rclpy ignores an
    undeclared one silently, so a typo would change nothing.
    """
    everyone = sorted({name for node in nodes for name in node.get_parameters_by_prefix('')})
    problems = []
    for name in sorted({name for node in nodes
                        for name, _ in ros_params.unknown_overrides(node)}):
        if name not in everyone:
            problems.append(not_declared(name, everyone,
                                         'the tracker or of any node of its pipeline'))
    if problems:
        raise InvalidParameterError('; '.join(problems))


def simulated_robot(path: str) -> dict:
    """Give sim_plant's robot from a params file as rcl would: ``/**``, then ``sim_plant``.

    Every key is used or refused: under ``/**`` (the layout config/wmr_control.yaml uses)
    and in the ``sim_plant`` section, each must be one sim_plant declares (robot.*, motor.*,
    encoder.*, truth.*, ...; a typo is refused with the closest name), and a section for
    any other node is refused (the file is the simulated robot, nothing else).
    """
    declared = sorted(spec.name for spec in SIM_PLANT_SPECS)
    try:
        sections = load_params_file(path)
    except InvalidParameterError as error:
        raise InvalidParameterError(str(error).replace('params_file', '--plant-params', 1)) \
            from None
    others = sorted(set(sections) - {'**', 'sim_plant'})
    if others:
        raise InvalidParameterError(f'--plant-params {path}: a section for {", ".join(others)}'
                                    ': the simulated robot takes /** and sim_plant only')
    robot = {}
    for section in ('**', 'sim_plant'):
        for name, value in sections.get(section, {}).items():
            if name not in declared:
                raise InvalidParameterError(f'--plant-params {path}: under '
                                            f'{"/**" if section == "**" else section}: '
                                            + not_declared(name, declared, 'sim_plant'))
            robot[name] = value
    return robot


class Pipeline:
    """The run's nodes, built from the tracker's values and the params file's sections.

    ``values`` are the tracker's parameters (cli/tracker.py's SPECS); ``file_params`` is
    ``load_params_file``'s result ({} without a file). What ``build`` has created is in
    ``nodes`` (the recorder apart: it spins on a thread of its own) also when it fails.
    """

    def __init__(self, context: Context, values: Dict[str, Any],
                 file_params: Dict[str, Dict[str, Any]], given: Iterable[str] = ()):
        self.context = context
        self.values = values
        self.file_params = file_params
        self.given = frozenset(given)       # the tracker's parameters the user set
        self.serial = values['backend'] == 'serial'
        self.nodes: List[Node] = []
        self.trajectory: Optional[Trajectory] = None
        # Clock time of the trajectory's t = 0: sim time 0, or start_delay after the
        # trajectory_publisher is built.
        self.t0_ns = 0
        self.trajectory_publisher: Optional[TrajectoryPublisher] = None
        self.kinematic: Optional[KinematicController] = None
        self.dynamic: Optional[DynamicController] = None
        self.recorder: Optional[Recorder] = None
        self.viewer: Optional[Node] = None
        self.sim: Optional[SimPlant] = None
        self.bridge: Optional[SerialBridge] = None

    def overrides(self, node_name: str, own: Dict[str, Any]) -> List[Parameter]:
        """Give a node's parameters: the file's /** keys, its section, then ``own``."""
        merged = dict(self.file_params.get('**', {}))
        merged.update(self.file_params.get(node_name, {}))
        merged.update(own)
        return [Parameter(name, value=value) for name, value in merged.items()]

    def start_pose_p(self, com_offset_m: float):
        """Start pose of P: the tracked point's start pose moved back to the axle."""
        given = [float(value) for value in self.values['start_pose']]
        if given in ([], [0.0]):
            start = self.trajectory.default_start_pose
        elif len(given) == 3 and all(math.isfinite(value) for value in given):
            start = tuple(given)
        else:
            raise InvalidParameterError(f'start_pose must be [x, y, theta], got {given!r}')
        offset = com_offset_m if self.values['tracked_point'] == 'C' else 0.0
        return offset_pose(start, -offset)

    def com_offset_m(self) -> float:
        """Give the tracked point C's offset [m] of the kinematic controller's model."""
        # The kinematic controller's model places the tracked point C: so does the start.
        return float(self.file_params.get('kinematic_controller', {}).get(
            'robot.com_offset', self.file_params.get('**', {}).get('robot.com_offset', 0.05)))

    def _tell_the_measurement(self) -> None:
        """Give dynamic_controller what the odometry's speeds are, from the back end.

        Encoder odometry (the serial robot's, sim_plant's with measurement encoders) gives
        each period's mean speed, at a resolution of one count over the period (mode adaptive
        learns accordingly, and ignores what the counts cannot resolve); the truth gives the
        speed at the stamp.
        """
        if self.serial:
            counts, noise = self.bridge.counts_per_rev, 0.0
            rate = float(self.bridge.values['telemetry_rate'])
        elif self.values['measurement'] == 'encoders':
            counts, noise = self.sim.encoder.counts_per_rev, self.sim.encoder.angle_noise_std_rad
            rate = float(self.values['rate'])
        else:
            counts, noise, rate = 0, 0.0, float(self.values['rate'])
        result = self.dynamic.set_parameters_atomically([
            Parameter('odom_speeds', value='period_mean' if counts else 'instant'),
            Parameter('encoder.counts_per_rev', value=int(counts)),
            Parameter('encoder.noise', value=float(noise)), Parameter('odom_rate', value=rate)])
        if not result.successful:
            raise InvalidParameterError(f"dynamic_controller refused the back end's "
                                        f'measurement: {result.reason}')

    def build(self) -> List[Node]:
        """Create the pipeline's nodes in the context (the recorder apart, see ``nodes``)."""
        values = self.values
        config = values['config']
        context = self.context
        sim_time = {} if self.serial else {'use_sim_time': True}
        # On a robot, t = 0 is start_delay after the trajectory is built, not after the
        # tracker started: timing a long path:FILE takes a while.
        start = ({'start_time': -1.0, 'start_delay': float(values['start_delay'])}
                 if self.serial else {'start_time': 0.0})
        self.trajectory_publisher = TrajectoryPublisher(
            context=context, parameter_overrides=self.overrides(
                'trajectory_publisher', dict(sim_time, trajectory=values['trajectory'],
                                             time_scale=float(values['time_scale']),
                                             duration=float(values['duration']),
                                             rate=float(values['rate']), **start)))
        self.nodes.append(self.trajectory_publisher)
        self.trajectory = self.trajectory_publisher.trajectory
        self.t0_ns = self.trajectory_publisher.start_ns
        self.kinematic = KinematicController(context=context, parameter_overrides=self.overrides(
            'kinematic_controller', dict(sim_time, tracked_point=values['tracked_point'])))
        self.nodes.append(self.kinematic)
        if values['record']:
            # First, so that it listens before anything is published.
            # The bag's robot description is drawn to the controllers' model.
            self.recorder = Recorder(context=context, parameter_overrides=self.overrides(
                'recorder', dict(sim_time, bag=values['record'],
                                 **{'robot.com_offset': self.com_offset_m()})))
        if config in ('b', 'c', 'd'):
            mode = {'b': 'inversion', 'c': 'computed_torque', 'd': 'adaptive'}[config]
            self.dynamic = DynamicController(
                context=context, parameter_overrides=self.overrides(
                    'dynamic_controller', dict(sim_time, mode=mode)))
            self.nodes.append(self.dynamic)
        self.nodes.append(self._backend(config))
        if self.dynamic is not None:
            self._tell_the_measurement()
        self.check_sections(self.nodes)
        if values['viewer']:
            from wmr_control.nodes.viewer import Viewer    # foxglove-sdk only when asked for
            # Drawn to the controllers' model, like the bag's robot description.
            given = {p.name: p.value for p in self.overrides('viewer', {})}
            settings = {name: given[name] for name in ('robot.wheel_radius', 'robot.half_track')
                        if name in given}
            settings.update(sim_time, port=int(values['viewer']))
            settings['robot.com_offset'] = self.com_offset_m()
            self.viewer = Viewer(context=context, parameter_overrides=[
                Parameter(name, value=value) for name, value in settings.items()])
            self.nodes.append(self.viewer)
        return self.nodes

    def check_sections(self, nodes: List[Node]) -> None:
        """Refuse params-file keys that no node of the pipeline declares (typos).

        A key in a node's own section must be that node's; a key under /** must be some
        node's (each node takes the ones it has). rclpy would ignore either silently.
        """
        by_name = {node.get_name(): node for node in nodes}
        everyone = sorted({name for node in nodes for name in node.get_parameters_by_prefix('')})
        problems = []
        for section, keys in self.file_params.items():
            if section == '**':
                known, where = everyone, 'any node of the pipeline'
            elif section in by_name:
                known, where = sorted(by_name[section].get_parameters_by_prefix('')), section
            else:
                continue   # a node this run does not start (another backend, say)
            for key in sorted(keys):
                if key not in known:
                    problems.append(f"under {section or '/**'}: "
                                    + not_declared(key, known, where))
        if problems:
            raise InvalidParameterError(f"params_file {self.values['params_file']}: "
                                        + '; '.join(problems))

    def _backend(self, config: str) -> Node:
        start = self.start_pose_p(self.com_offset_m())
        if self.serial:
            if config == 'a':
                raise InvalidParameterError('config a is the ideal velocity plant: it exists '
                                            'only in simulation; use config b or c with '
                                            'backend serial')
            # The robot is assumed placed at the trajectory's start pose.
            self.bridge = SerialBridge(context=self.context, parameter_overrides=self.overrides(
                'serial_bridge', {'port': self.values['port'], 'start.x': start[0],
                                  'start.y': start[1], 'start.theta': start[2]}))
            return self.bridge
        own = {'rate': float(self.values['rate']),
               'real_time_factor': float(self.values['real_time_factor']),
               'measurement': self.values['measurement'], 'seed': int(self.values['seed'])}
        self.sim = SimPlant(context=self.context, parameter_overrides=self.overrides(
            'sim_plant', {**self.file_or_tracker('sim_plant', own),
                          'model': 'kinematic' if config == 'a' else 'dynamic',
                          'start.x': start[0], 'start.y': start[1], 'start.theta': start[2],
                          'autostart': False}))
        return self.sim

    def file_or_tracker(self, node_name: str, own: Dict[str, Any]) -> Dict[str, Any]:
        """Give the tracker's ``own`` values for a node, or refuse the file's that differ.

        The tracker runs every node at its rate, real_time_factor and measurement: a file
        value of the node's (its section or /**) that differs is refused, never dropped.
        The seed is the robot's alone: the file's holds unless the tracker's was set too.
        """
        in_file = dict(self.file_params.get('**', {}))
        in_file.update(self.file_params.get(node_name, {}))
        chosen = dict(own)
        for name, value in own.items():
            if name not in in_file:
                continue
            if name == 'seed' and name not in self.given:
                chosen[name] = in_file[name]
            elif in_file[name] != value:
                raise InvalidParameterError(
                    f"params_file {self.values['params_file']}: {node_name}'s {name} "
                    f"{in_file[name]!r} differs from the tracker's {value!r}: give the "
                    f"tracker -p {name}:={in_file[name]} (it sets every node's), or drop "
                    'it from the file')
        return chosen

    def connected(self) -> bool:
        """Tell whether every node hears the others (and the recorder every topic)."""
        backend = self.bridge if self.serial else self.sim
        checks = [backend.odom_publisher, self.trajectory_publisher.trajectory_publisher,
                  self.kinematic.cmd_publisher, self.kinematic.error_publisher]
        if self.dynamic is not None:
            checks += [self.dynamic.duty_publisher, self.dynamic.torque_publisher]
        recorded = ['reference', 'odom', 'cmd_vel', 'tracking_error'] + (
            ['wheel_torque', 'wheel_duty'] if self.dynamic is not None else []) + (
            [] if self.serial else ['ground_truth'])
        return (all(publisher.get_subscription_count() > 0 for publisher in checks)
                and (self.recorder is None or self.recorder.ready(recorded)))

    def resolution_m(self) -> Optional[float]:
        """Give one encoder count of wheel travel [m] (None on the ideal plant)."""
        if self.bridge is not None:
            robot, counts = self.bridge.odometry.robot, self.bridge.counts_per_rev
        elif self.sim is not None and not self.sim.kinematic:
            robot, counts = self.sim.robot, self.sim.encoder.counts_per_rev
        else:
            return None
        return 2.0 * math.pi * robot.wheel_radius_m / counts
