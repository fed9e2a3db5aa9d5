"""ROS parameters: declared with descriptions and ranges, validated into core dataclasses.

Robot and motor parameters have the same names in every node (``robot.mass``, ``motor.gear_ratio``,
...), so one YAML section ``/**: ros__parameters:`` sets them for the whole graph.
"""

from dataclasses import fields
import difflib
from typing import Any, Callable, Dict, Iterable, List, Optional, Sequence, Tuple

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.node import Node
from rclpy.parameter import Parameter

from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import RobotParams
from wmr_control.errors import InvalidParameterError, WmrError

BIG = 1.0e9


class Spec:
    """One parameter: name, default, description, and an optional numeric range."""

    def __init__(self, name: str, default: Any, description: str,
                 low: Optional[float] = None, high: Optional[float] = None,
                 choices: Sequence[str] = (), field: Optional[str] = None,
                 read_only: bool = False):
        self.name = name
        self.read_only = read_only     # read at start only: `ros2 param set` is refused
        self.default = default
        self.description = description
        self.low = low
        self.high = high
        self.choices = tuple(choices)
        self.field = field

    def descriptor(self) -> ParameterDescriptor:
        """Build the ParameterDescriptor, ranges included, that `ros2 param describe` shows."""
        text = self.description
        if self.choices:
            text += f' (one of: {", ".join(self.choices)})'
        if self.read_only:
            text += ' (read at start only)'
        descriptor = ParameterDescriptor(description=text, read_only=self.read_only)
        # Ranges for numbers only (bool is an int in Python, but not a ROS integer).
        numeric = not isinstance(self.default, bool)
        if numeric and (self.low is not None or self.high is not None):
            low = -BIG if self.low is None else self.low
            high = BIG if self.high is None else self.high
            if isinstance(self.default, int):
                descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high),
                                                         step=1)]
            elif isinstance(self.default, float):
                descriptor.floating_point_range = [FloatingPointRange(
                    from_value=float(low), to_value=float(high), step=0.0)]
        return descriptor


#: For several robots in one graph: every frame id a node writes gets this prefix
#: ('robot1/' makes robot1/odom and robot1/base_link), as a namespace moves the topics.
FRAME_PREFIX = Spec('frame_prefix', '', 'prefix of every frame id this node writes, e.g. '
                    'robot1/ for several robots (a namespace moves topics, not frames)',
                    read_only=True)


#: Like diff_drive_controller's enable_odom_tf: the odometry's pose on /tf too.
ENABLE_ODOM_TF = Spec('enable_odom_tf', True, 'publish the odometry as the transform '
                      'odom -> base_link on /tf, at its stamp (RViz, Nav2, robot_localization '
                      'read it there)', read_only=True)


def _robot_specs() -> List[Spec]:
    defaults = RobotParams()
    rows = [
        ('robot.mass', 'mass_kg', 'robot mass [kg]', 1e-6, None),
        ('robot.inertia', 'inertia_kg_m2', 'moment of inertia about the centre of mass [kg m^2]',
         1e-9, None),
        ('robot.wheel_radius', 'wheel_radius_m', 'wheel radius [m]', 1e-6, None),
        ('robot.half_track', 'half_track_m', 'half the distance between the wheels [m]', 1e-6,
         None),
        ('robot.wheel_diameter_ratio', 'wheel_diameter_ratio', "the right wheel's diameter "
         "over the left's (calibrate --odometry measures it): the odometry counts each wheel "
         'by its own radius, whose mean is robot.wheel_radius', 0.5, 2.0),
        ('robot.com_offset', 'com_offset_m',
         'distance from the axle midpoint P forward to the centre of mass C [m]', -10.0, 10.0),
        ('robot.viscous_friction', 'viscous_friction_N_m_s',
         'viscous friction per wheel [N m per rad/s]', 0.0, None),
        ('robot.coulomb_friction', 'coulomb_friction_N_m', 'Coulomb friction per wheel [N m]',
         0.0, None),
    ]
    return [Spec(name, float(getattr(defaults, field)), text, low, high, field=field)
            for name, field, text, low, high in rows]


def _motor_specs() -> List[Spec]:
    defaults = MotorParams()
    rows = [
        ('motor.resistance', 'armature_resistance_ohm', 'armature resistance [ohm]', 1e-6, None),
        ('motor.torque_constant', 'torque_constant_N_m_per_A',
         'torque constant at the motor shaft [N m/A]', 1e-9, None),
        ('motor.back_emf_constant', 'back_emf_constant_V_s_per_rad',
         'back-EMF constant at the motor shaft [V s/rad]', 1e-9, None),
        ('motor.gear_ratio', 'gear_ratio', 'motor turns per wheel turn', 1e-6, None),
        ('motor.efficiency', 'gearbox_efficiency', 'gearbox efficiency (0, 1]', 1e-6, 1.0),
        ('motor.battery_voltage', 'battery_voltage_V', 'battery voltage at the driver [V]', 1e-3,
         None),
        ('motor.deadband', 'deadband_duty', 'duty at or below which the motor gets 0 V', 0.0,
         0.99),
        ('motor.max_duty', 'max_duty', 'largest duty the driver applies', 1e-3, 1.0),
        ('motor.max_current', 'max_current_A', 'current limit per motor [A]: the dynamic '
         'controller keeps |V duty - k_e w| / R under it, sim_plant models it; 0: none', 0.0,
         None),
        ('motor.battery_resistance', 'battery_resistance_ohm', "the battery's internal and "
         "wiring resistance [ohm]: sim_plant's battery sags by it times the motors' current",
         0.0, None),
    ]
    return [Spec(name, float(getattr(defaults, field)), text, low, high, field=field)
            for name, field, text, low, high in rows]


ROBOT_SPECS = _robot_specs()
MOTOR_SPECS = _motor_specs()
#: The robot's geometry alone: what draws the robot and turns wheel angles into a pose.
GEOMETRY_SPECS = [spec for spec in ROBOT_SPECS
                  if spec.name in ('robot.wheel_radius', 'robot.half_track', 'robot.com_offset',
                                   'robot.wheel_diameter_ratio')]


def _as_double(spec: Spec, parameter: Parameter) -> Optional[Parameter]:
    """Give an integer value of a double parameter as a double (None: no integer for one)."""
    default = spec.default
    if isinstance(default, float) and parameter.type_ == Parameter.Type.INTEGER:
        return Parameter(parameter.name, Parameter.Type.DOUBLE, float(parameter.value))
    if isinstance(default, list) and default and all(isinstance(x, float) for x in default) \
            and parameter.type_ == Parameter.Type.INTEGER_ARRAY:
        return Parameter(parameter.name, Parameter.Type.DOUBLE_ARRAY,
                         [float(x) for x in parameter.value])
    return None


def declare(node: Node, specs: Iterable[Spec]) -> None:
    """Declare every parameter of ``specs`` on ``node`` with its descriptor.

    A double takes an integer too, as users type it (``real_time_factor:=2``, ``-p
    start_x:=1``, ``mass: 10`` in a params file, ``ros2 param set ... 2``): rclpy would
    refuse it for the type of the default.
    """
    specs = list(specs)
    overrides = getattr(node, '_parameter_overrides', None) or {}
    for spec in specs:
        given = overrides.get(spec.name)
        double = None if given is None else _as_double(spec, given)
        if double is None:
            node.declare_parameter(spec.name, spec.default, spec.descriptor())
        else:
            node.declare_parameter(spec.name, double.value, spec.descriptor(),
                                   ignore_override=True)
    by_name = {spec.name: spec for spec in specs}

    def doubles(changes: List[Parameter]) -> List[Parameter]:
        changed = []
        for change in changes:
            spec = by_name.get(change.name)
            double = None if spec is None else _as_double(spec, change)
            changed.append(change if double is None else double)
        return changed
    node.add_pre_set_parameters_callback(doubles)


def unknown_overrides(node: Node) -> List[Tuple[str, Optional[str]]]:
    """Give the overrides ``node`` never declared, each with its closest declared name.

    Overrides come from params files and -p; rclpy ignores undeclared ones silently, so a
    typo would change nothing. The closest name is None when nothing is close.
    """
    overrides = getattr(node, '_parameter_overrides', None) or {}
    known = sorted(node.get_parameters_by_prefix(''))
    unknown = []
    for name in sorted(overrides):
        if node.has_parameter(name):
            continue
        close = difflib.get_close_matches(name, known, n=1, cutoff=0.75)
        unknown.append((name, close[0] if close else None))
    return unknown


def warn_about_typos(node: Node) -> None:
    """Log a warning for each undeclared override that looks like a declared name."""
    for name, closest in unknown_overrides(node):
        if closest is not None:
            node.get_logger().warning(f"parameter '{name}' is not one of {node.get_name()}'s "
                                      f"and is ignored: did you mean '{closest}'?")


def values(node: Node, specs: Iterable[Spec],
           changes: Sequence[Parameter] = ()) -> Dict[str, Any]:
    """Give the current values of ``specs`` with the pending ``changes`` applied (by name)."""
    pending = {parameter.name: parameter.value for parameter in changes}
    return {spec.name: pending.get(spec.name, node.get_parameter(spec.name).value)
            for spec in specs}


def check_choices(specs: Iterable[Spec], current: Dict[str, Any]) -> None:
    """Raise InvalidParameterError if a string parameter is not one of its choices."""
    for spec in specs:
        if spec.choices and current[spec.name] not in spec.choices:
            raise InvalidParameterError(
                f'{spec.name} must be one of {", ".join(spec.choices)}, '
                f'got {current[spec.name]!r}')


def robot_params(current: Dict[str, Any]) -> RobotParams:
    """Build RobotParams from parameter values (raises InvalidParameterError naming the field)."""
    return RobotParams(**{spec.field: float(current[spec.name]) for spec in ROBOT_SPECS})


def geometry(current: Dict[str, Any]) -> RobotParams:
    """Build RobotParams from GEOMETRY_SPECS' values (the rest of the robot at defaults)."""
    return RobotParams(**{spec.field: float(current[spec.name]) for spec in GEOMETRY_SPECS})


def motor_params(current: Dict[str, Any]) -> MotorParams:
    """Build MotorParams from parameter values."""
    return MotorParams(**{spec.field: float(current[spec.name]) for spec in MOTOR_SPECS})


def model_values(robot: RobotParams, motor: MotorParams) -> Dict[str, float]:
    """Give every robot.* and motor.* parameter's value (robot_params and motor_params back)."""
    return ({spec.name: float(getattr(robot, spec.field)) for spec in ROBOT_SPECS}
            | {spec.name: float(getattr(motor, spec.field)) for spec in MOTOR_SPECS})


def validating_callback(node: Node, specs: Sequence[Spec],
                        build: Callable[[Dict[str, Any]], Any],
                        apply: Callable[[Any], None]):
    """Make an on-set-parameters callback: rebuild the node's configuration, refuse if invalid.

    ``build(values)`` turns the would-be values into the node's configuration (raising a
    ValueError with a reason if they are invalid); on success ``apply`` installs it. A refused
    change leaves the node running with its old values.
    """
    names = {spec.name for spec in specs}

    def callback(changes: List[Parameter]) -> SetParametersResult:
        relevant = [change for change in changes if change.name in names]
        if not relevant:
            return SetParametersResult(successful=True)
        try:
            configuration = build(values(node, specs, relevant))
        except (WmrError, ValueError, TypeError) as error:
            node.get_logger().warning(f'parameter change refused: {error}')
            return SetParametersResult(successful=False, reason=str(error))
        apply(configuration)
        return SetParametersResult(successful=True)
    return callback


def declare_start_only(node: Node, specs: Sequence[Spec]) -> Dict[str, Any]:
    """Declare ``specs``, refuse every live change to them, and give their values."""
    declare(node, specs)
    current = values(node, specs)
    node.add_on_set_parameters_callback(start_only_callback(node, specs))
    return current


def start_only_callback(node: Node, specs: Sequence[Spec]):
    """Make an on-set-parameters callback that refuses every change to ``specs``.

    For a node that reads its parameters at start only: a live change must be refused, not
    accepted and ignored.
    """
    names = {spec.name for spec in specs}

    def callback(changes: List[Parameter]) -> SetParametersResult:
        refused = sorted(change.name for change in changes if change.name in names)
        if not refused:
            return SetParametersResult(successful=True)
        reason = (f"{', '.join(refused)}: {node.get_name()} reads its parameters at start "
                  'only; restart it with the new value')
        return SetParametersResult(successful=False, reason=reason)
    return callback


def dataclass_summary(instance) -> str:
    """`name=value` pairs of a dataclass, for log lines."""
    return ', '.join(f'{field.name}={getattr(instance, field.name)!r}'
                     for field in fields(instance))


def pose_param(values_: Dict[str, Any], prefix: str) -> Tuple[float, float, float]:
    """(x, y, theta) from ``prefix.x``, ``prefix.y``, ``prefix.theta``."""
    return (float(values_[f'{prefix}.x']), float(values_[f'{prefix}.y']),
            float(values_[f'{prefix}.theta']))
