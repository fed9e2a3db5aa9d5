"""The base under a driver through the firmware: cmd_vel at the robot, measured on the floor.

    python -m bench.bench_base_firmware [--robots 0.75 1.25] [--models default identified]
                                        [--scenarios step_v step_w teleop nav2] [--short]

bench_base.py's scenarios and unknown robots (mass and inertia 25 % off, friction the model
lacks, a 4 % dead band), driven the way a user's robot is: a driver node publishes
TwistStamped on ``cmd_vel`` at its rate (wall time), dynamic_controller (the package's
defaults for a driver's command, ``odom_speeds: period_mean`` as robot.launch.xml sets it)
answers each odometry message of serial_bridge, and the firmware runs in simavr on the
project's plant (the harness, in real time). The Nav2-like driver steers by the bridge's
odometry, as Nav2 would. What is scored is what the simulated robot did: its true velocity,
every millisecond (the harness's ``pose`` events), the duty at its motor pins (``pwm``,
saturated at full duty), the commands placed on the harness's clock by the frames it
received. "identified" is bench_base's model of the same robot (random duties, the mass
weighed: what ``calibrate`` gives), the harness's plant being the Python one (tested equal).

Printed as bench_base's table (its columns; the rise's profile and full-duty figures from
the same functions).
"""

import argparse
import math
import os
from pathlib import Path
import sys
import tempfile
import time
from typing import Dict, List, Sequence, Tuple

from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.parameter import Parameter

from bench import bench_base
from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import RobotParams
from wmr_control.core.shaping import CmdVelShaper, ShapingParams
from wmr_control.nodes.dynamic_controller import DynamicController
from wmr_control.nodes.serial_bridge import SerialBridge
from wmr_control.ros import params as ros_params
from wmr_control.ros.convert import odometry_pose
from wmr_sim.base_loop import BaseRun, shaped_rise_time, step_driver, teleop_driver
from wmr_sim.plant import PlantParams

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))
from firmware_helpers import build, Harness, write_robot  # noqa: E402,I100
from ros_helpers import RosHarness  # noqa: E402,I100

#: Scenario keys -> bench_base's names.
SCENARIOS = {'step_v': 'step v 0.3 m/s', 'step_w': 'step w 1 rad/s', 'teleop': 'teleop 10 Hz',
             'nav2': 'Nav2-like 20 Hz'}
MODELS = ('default', 'identified')
#: At rest before each scenario and after it (the robot settles; the tail is scored).
REST_S = 1.0
#: dynamic_controller's cmd_vel.link_delay: one telemetry period (robot.launch.xml's).
LINK_DELAY_S = 0.01
#: Full duty at the pins: the driver saturated.
FULL_DUTY = 0.999


def model_parameters(robot: RobotParams, motor: MotorParams) -> List[Parameter]:
    """dynamic_controller's robot.* and motor.* for this model."""
    return [Parameter(name, value=value)
            for name, value in ros_params.model_values(robot, motor).items()]


class FirmwareBase:
    """One simulated robot under the firmware, its bridge and dynamic_controller, a driver."""

    def __init__(self, folder: Path, plant: PlantParams, model: Tuple[RobotParams, MotorParams],
                 domain_id: int):
        self.plant = plant
        # The harness's encoders (3200 quadrature states a turn) as the firmware counts
        # them (x2: 1600 a turn, the bridge's default).
        robot_file = write_robot(folder / 'robot.txt', self.plant.robot, self.plant.motor)
        self.harness = Harness(folder / 'link', robot=robot_file, pose_period_us=1000).start()
        self.ros = RosHarness(domain_id)
        self.bridge = self.ros.add(SerialBridge(context=self.ros.context, parameter_overrides=[
            Parameter('port', value=str(self.harness.link))]))
        self.dynamic = self.ros.add(DynamicController(
            context=self.ros.context, parameter_overrides=[
                Parameter('odom_speeds', value='period_mean'),
                Parameter('cmd_vel.link_delay', value=LINK_DELAY_S),
                Parameter('encoder.counts_per_rev', value=self.bridge.counts_per_rev)]
            + model_parameters(*model)))
        self.driver = self.ros.node('driver')
        self.cmd_publisher = self.driver.create_publisher(TwistStamped, 'cmd_vel', 10)
        self.pose = (0.0, 0.0, 0.0)
        self.driver.create_subscription(Odometry, 'odom', self.odom_callback, 10)
        self.commands: List[Tuple[int, float, float]] = []   # (monotonic ns, v, w)
        if not self.ros.spin_until(lambda: self.bridge.stats['telemetry'] > 10
                                   and self.cmd_publisher.get_subscription_count() > 0, 20.0):
            self.close()
            raise RuntimeError('the bridge never reached the firmware in simavr')

    def odom_callback(self, msg: Odometry) -> None:
        """Keep the odometry's pose for a driver that steers by it (Nav2-like)."""
        self.pose = odometry_pose(msg)

    def drive(self, driver, rate_hz: float, seconds: float) -> None:
        """Publish the driver's commands at its rate for ``seconds`` of wall time."""
        start = time.monotonic()
        period = 1.0 / rate_hz
        k = 0
        while True:
            due = start + k * period
            t = due - start
            if t >= seconds:
                break
            self.ros.spin_until(lambda: time.monotonic() >= due, period + 1.0)
            v, w = driver(t, self.pose)
            msg = TwistStamped()
            msg.header.stamp = self.driver.get_clock().now().to_msg()
            msg.header.frame_id = 'base_link'
            msg.twist.linear.x, msg.twist.angular.z = float(v), float(w)
            self.commands.append((time.monotonic_ns(), float(v), float(w)))
            self.cmd_publisher.publish(msg)
            k += 1
        # The last command holds to the end, as the driver's next would have come then.
        end = start + seconds
        self.ros.spin_until(lambda: time.monotonic() >= end, period + 1.0)

    def scenario(self, name: str, spec: dict) -> BaseRun:
        """Rest, the scenario, rest; give what the robot did, every millisecond."""
        stop = step_driver(0.0, 0.0)
        self.drive(stop, 20.0, REST_S)
        first = len(self.harness.poses)
        self.drive(_from_here(self._driver(name, spec), self.pose), spec['rate'],
                   spec['seconds'])
        self.drive(stop, 20.0, REST_S)
        return _scenario_only(self._samples(first), spec['seconds'])

    @staticmethod
    def _driver(name: str, spec: dict):
        if name.startswith('teleop'):
            return teleop_driver(bench_base.TELEOP_KEYS)
        return bench_base._driver(name, spec)

    def _samples(self, first: int) -> BaseRun:
        """Give the robot's run since pose ``first`` as bench_base's samples (harness clock)."""
        poses = list(self.harness.poses[first:])
        _, pwm, received = self.harness.snapshot()
        # Simulated time runs with the wall clock, a little behind at times (the harness's
        # lag): each command at the offset of the frames the harness received about then.
        frames_wall_us = np.array([frame.wall_ns * 1e-3 for frame in received])
        offsets_us = np.array([frame.sim_us - frame.wall_ns * 1e-3 for frame in received])
        order = np.argsort(frames_wall_us)
        command_wall_us = np.array([ns * 1e-3 for ns, _, _ in self.commands])
        command_us = command_wall_us + np.interp(command_wall_us, frames_wall_us[order],
                                                 offsets_us[order])
        pwm_us = np.array([change.sim_us for change in pwm])
        robot = self.plant.robot
        rows = []
        for pose in poses:
            k = int(np.searchsorted(command_us, pose.sim_us, side='right')) - 1
            v_cmd, w_cmd = (self.commands[k][1:] if k >= 0 else (0.0, 0.0))
            j = int(np.searchsorted(pwm_us, pose.sim_us, side='right')) - 1
            right, left = (pwm[j].right, pwm[j].left) if j >= 0 else (0.0, 0.0)
            rows.append((pose.sim_us * 1e-6, v_cmd, w_cmd, pose.v, pose.w,
                         (pose.v + robot.half_track_m * pose.w) / robot.wheel_radius_m,
                         (pose.v - robot.half_track_m * pose.w) / robot.wheel_radius_m,
                         right, left, float(max(abs(right), abs(left)) >= FULL_DUTY),
                         pose.x, pose.y, pose.theta))
        samples = np.array(rows)
        samples[:, 0] -= samples[0, 0]
        return BaseRun(samples, 0.01)

    def close(self) -> None:
        """Stop the nodes, then the simulated robot."""
        self.ros.close()
        self.harness.stop()


def _from_here(driver, start: Tuple[float, float, float]):
    """Give the driver the pose relative to ``start``: its path begins where the robot is.

    The scenarios run one after the other on one robot; a Nav2-like path laid from the
    origin would start wherever the steps before left it (the RMS error had doubled).
    """
    x0, y0, theta0 = start
    cos0, sin0 = math.cos(theta0), math.sin(theta0)

    def drive(t: float, pose):
        x, y, theta = pose
        dx, dy = x - x0, y - y0
        return driver(t, (cos0 * dx + sin0 * dy, -sin0 * dx + cos0 * dy, theta - theta0))
    return drive


def measure(mass_scales: Sequence[float], models: Sequence[str], scenario_keys: Sequence[str],
            short: bool = False, domain_id: int = 77) -> List[Dict]:
    """One row per robot, model and scenario, bench_base's columns."""
    specs = bench_base.scenarios(tiny=short)
    rows = []
    build()
    for mass_scale in mass_scales:
        plant = bench_base.unknown_robot(mass_scale)
        for model in models:
            robot, motor = ((bench_base.MODEL_ROBOT, bench_base.MODEL_MOTOR) if model == 'default'
                            else bench_base.identified_model(plant))
            label = ('model (default, uncalibrated)' if model == 'default'
                     else 'model (identified)') + ', firmware'
            with tempfile.TemporaryDirectory() as folder:
                base = FirmwareBase(Path(folder), plant, (robot, motor), domain_id)
                try:
                    for key in scenario_keys:
                        name = SCENARIOS[key]
                        spec = specs[name]
                        row = dict(robot=f'mass x{mass_scale:g}', scenario=name,
                                   controller=label,
                                   **bench_base.score(name, spec, base.scenario(name, spec)))
                        if spec['step'] is not None:
                            row.update(profile_rise_s=shaped_rise_time(
                                CmdVelShaper(robot, motor, ShapingParams()), *spec['step']),
                                full_duty_rise_s=bench_base.full_duty_rise(plant,
                                                                           *spec['step']))
                        rows.append(row)
                finally:
                    base.close()
    return rows


def _scenario_only(result: BaseRun, seconds: float) -> BaseRun:
    """Keep the scenario's own ``seconds`` from its first command that moves (as bench_base)."""
    moving = np.nonzero((result.column('v_cmd') != 0) | (result.column('w_cmd') != 0))[0]
    if not len(moving):
        return result
    t = result.column('t') - result.column('t')[moving[0]]
    samples = result.samples[(t >= 0.0) & (t <= seconds)].copy()
    samples[:, 0] -= samples[0, 0]
    return BaseRun(samples, result.control_period_s)


def main(argv=None) -> int:
    """Measure and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--robots', nargs='+', type=float, default=[0.75, 1.25],
                        help='mass and inertia scales of the unknown robot')
    parser.add_argument('--models', nargs='+', choices=MODELS, default=list(MODELS))
    parser.add_argument('--scenarios', nargs='+', choices=sorted(SCENARIOS),
                        default=['step_v', 'step_w', 'nav2', 'teleop'])
    parser.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', 77)),
                        help='ROS domain of the run (default: ROS_DOMAIN_ID, else 77)')
    parser.add_argument('--short', action='store_true',
                        help="bench_base's tiny scenarios (shorter holds): a smoke test")
    args = parser.parse_args(argv)
    rows = measure(args.robots, args.models, args.scenarios, args.short, args.domain)
    print(bench_base.table(rows))
    return 0


if __name__ == '__main__':
    sys.exit(main())
