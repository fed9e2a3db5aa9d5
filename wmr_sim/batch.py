"""N robots at once: the closed loop of ``closed_loop.simulate`` on numpy arrays.

For Monte Carlo sweeps: every robot has its own plant and controller-model parameters (shape
(N,) arrays), all follow the same trajectory at the same rate, in configuration b or c. The
equations are those of the scalar modules (kanayama.py, computed_torque.py, motor.py,
plant.py), written here elementwise; ``test_batch.py`` checks that every robot's run equals
the single-robot simulator's to 1e-9. The true state is fed back (no encoder model).
"""

from dataclasses import dataclass
from typing import Dict, Optional, Sequence

import numpy as np

from wmr_control.core.computed_torque import DynamicGains
from wmr_control.core.kanayama import heading_gain, KanayamaGains
from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import point_offset_m, Pose, RobotParams
from wmr_control.core.trajectories import Trajectory
from wmr_control.errors import InvalidParameterError

TWO_PI = 2.0 * np.pi
#: numpy: this module's arrays (the reference); numba: wmr_sim/compiled.py's kernel.
ENGINES = ('numpy', 'numba')


@dataclass
class BatchModel:
    """Robot and motor parameters of N robots, arrays of shape (N,), SI units."""

    mass: np.ndarray
    inertia: np.ndarray
    wheel_radius: np.ndarray
    half_track: np.ndarray
    com_offset: np.ndarray
    viscous: np.ndarray
    coulomb: np.ndarray
    coulomb_speed: np.ndarray
    torque_per_volt: np.ndarray
    back_emf: np.ndarray
    battery: np.ndarray
    deadband: np.ndarray
    max_duty: np.ndarray

    @staticmethod
    def from_params(robots: Sequence[RobotParams], motors: Sequence[MotorParams]) -> 'BatchModel':
        """Stack per-robot dataclasses (validated there) into arrays."""
        if len(robots) != len(motors):
            raise InvalidParameterError(f'{len(robots)} robots but {len(motors)} motors')
        if any(m.max_current_A for m in motors):
            raise InvalidParameterError(
                'the batch simulator has no driver current limit: set max_current_A to 0, '
                'or use the scalar simulator (wmr_sim.plant)')

        def column(values):
            return np.array(values, dtype=float)
        return BatchModel(
            column([r.mass_kg for r in robots]), column([r.inertia_kg_m2 for r in robots]),
            column([r.wheel_radius_m for r in robots]), column([r.half_track_m for r in robots]),
            column([r.com_offset_m for r in robots]),
            column([r.viscous_friction_N_m_s for r in robots]),
            column([r.coulomb_friction_N_m for r in robots]),
            column([r.coulomb_speed_rad_s for r in robots]),
            column([m.torque_per_volt_N_m_per_V for m in motors]),
            column([m.wheel_back_emf_V_s_per_rad for m in motors]),
            column([m.battery_voltage_V for m in motors]),
            column([m.deadband_duty for m in motors]),
            column([m.max_duty for m in motors]))

    def __post_init__(self):
        # Most robots have no dead band: then the duty maps are plain products.
        self._no_deadband = not np.any(self.deadband)

    @property
    def size(self) -> int:
        """Number of robots."""
        return self.mass.size

    def friction(self, wheel_speed: np.ndarray) -> np.ndarray:
        """Friction torque opposing each wheel, like dynamics.wheel_friction_N_m."""
        torque = self.viscous * wheel_speed
        has_coulomb = self.coulomb != 0.0
        if has_coulomb.any():
            torque = torque + np.where(
                has_coulomb, self.coulomb * np.tanh(wheel_speed / self.coulomb_speed), 0.0)
        return torque

    def voltage(self, duty: np.ndarray) -> np.ndarray:
        """Armature voltage for duty, like DcMotor.voltage_V."""
        duty = np.minimum(np.maximum(duty, -self.max_duty), self.max_duty)
        if self._no_deadband:
            return duty * self.battery
        magnitude = np.abs(duty)
        scaled = self.max_duty * (magnitude - self.deadband) / (self.max_duty - self.deadband)
        return np.where(magnitude <= self.deadband, 0.0,
                        np.copysign(scaled * self.battery, duty))

    def duty_for_torque(self, torque: np.ndarray, wheel_speed: np.ndarray):
        """Duty and saturation flags, like DcMotor.duty_for_torque."""
        voltage = torque / self.torque_per_volt + self.back_emf * wheel_speed
        if self._no_deadband:
            duty = voltage / self.battery
            saturated = np.abs(duty) > self.max_duty
            return np.minimum(np.maximum(duty, -self.max_duty), self.max_duty), saturated
        scaled = np.abs(voltage) / self.battery
        saturated = scaled > self.max_duty
        scaled = np.minimum(scaled, self.max_duty)
        magnitude = self.deadband + scaled * (self.max_duty - self.deadband) / self.max_duty
        return np.where(voltage == 0.0, 0.0, np.copysign(magnitude, voltage)), saturated


@dataclass
class BatchResult:
    """Per-robot signals over time: arrays of shape (steps, N)."""

    t: np.ndarray
    e_x: np.ndarray
    e_y: np.ndarray
    e_theta: np.ndarray
    tau_right: np.ndarray           # commanded at t
    tau_left: np.ndarray
    saturated: np.ndarray
    tau_right_delivered: np.ndarray  # the motors' mean over the period after t
    tau_left_delivered: np.ndarray

    def metrics(self, settle_time_s: Optional[float] = None) -> Dict[str, np.ndarray]:
        """Compute the study's metrics for every robot, arrays of shape (N,)."""
        from wmr_control.core.metrics import tracking_metrics
        results = []
        position = np.hypot(self.e_x, self.e_y)
        for index in range(self.e_x.shape[1]):
            results.append(tracking_metrics(
                self.t, position[:, index], self.e_theta[:, index],
                np.column_stack([self.tau_right_delivered[:, index],
                                 self.tau_left_delivered[:, index]]),
                self.saturated[:, index], settle_time_s,
                commanded_torques_N_m=np.column_stack([self.tau_right[:, index],
                                                       self.tau_left[:, index]])))
        return {key: np.array([np.nan if r[key] is None else r[key] for r in results])
                for key in results[0] if not isinstance(results[0][key], list)}


def _wrap(angle: np.ndarray) -> np.ndarray:
    # Like math.remainder(angle, 2 pi), for the small angles the loop produces.
    return angle - TWO_PI * np.rint(angle / TWO_PI)


def simulate_batch(trajectory: Trajectory, plant: BatchModel, config: str = 'c',
                   controller: Optional[BatchModel] = None, tracked_point: str = 'P',
                   rate_hz: float = 100.0, duration_s: Optional[float] = None,
                   kanayama: KanayamaGains = KanayamaGains(),
                   dynamic: DynamicGains = DynamicGains(), start_pose: Optional[Pose] = None,
                   max_substep_s: float = 1e-3, engine: str = 'numpy') -> BatchResult:
    """Run N closed loops side by side (configuration b or c).

    ``engine='numba'``: each robot's loop compiled (wmr_sim/compiled.py), the robots spread
    over the cores; the same result to 1e-9 (test_compiled.py).
    """
    if config not in ('b', 'c'):
        raise InvalidParameterError(f'simulate_batch runs configurations b and c, got {config!r}')
    if engine not in ENGINES:
        raise InvalidParameterError(f'engine must be one of {ENGINES}, got {engine!r}')
    if not max_substep_s > 0.0:
        raise InvalidParameterError(f'max_substep_s must be > 0, got {max_substep_s!r}')
    model = plant if controller is None else controller
    point_offset_m(RobotParams(), tracked_point)  # validates the name
    # The tracked point is where the controllers' model puts it (the scalar simulator's and
    # the ROS nodes' convention); its error is the one steered and reported.
    model_offset = model.com_offset if tracked_point == 'C' else np.zeros(model.size)
    offset = model_offset
    duration = trajectory.duration_s if duration_s is None else duration_s
    dt = 1.0 / rate_hz
    steps = int(round(duration * rate_hz)) + 1
    substeps = max(1, int(np.ceil(dt / max_substep_s - 1e-9)))
    h = dt / substeps
    start = trajectory.default_start_pose if start_pose is None else start_pose
    n = plant.size
    x = np.full(n, start[0]) - offset * np.cos(start[2])
    y = np.full(n, start[1]) - offset * np.sin(start[2])
    if engine == 'numba':
        return _simulate_compiled(trajectory, plant, model, config, offset, kanayama, dynamic,
                                  np.column_stack([x, y, np.full(n, float(start[2]))]), dt,
                                  steps, substeps)
    state = np.zeros((6, n))  # x, y, theta, v, w, s: the rows of plant.py's state
    state[0], state[1], state[2] = x, y, float(start[2])
    constants = _PlantConstants(plant)
    names = ('e_x', 'e_y', 'e_theta', 'tau_right', 'tau_left', 'tau_right_delivered',
             'tau_left_delivered')
    out = {name: np.empty((steps, n)) for name in names}
    saturated_log = np.empty((steps, n), dtype=bool)
    k_x, k_y = kanayama.k_x_1_s, kanayama.k_y_1_m2
    for k in range(steps):
        t = k * dt
        ref = trajectory.sample(t)
        k_th = heading_gain(kanayama, ref.v_m_s)
        x, y, v, w = state[0], state[1], state[3], state[4]
        theta = state[2]  # cos and sin do not need it wrapped
        cos_t, sin_t = np.cos(theta), np.sin(theta)
        px, py = x + offset * cos_t, y + offset * sin_t
        dx, dy = ref.x_m - px, ref.y_m - py
        e_x, e_y = cos_t * dx + sin_t * dy, -sin_t * dx + cos_t * dy
        e_th = _wrap(ref.theta_rad - theta)
        sin_e, cos_e = np.sin(e_th), np.cos(e_th)
        v_c = ref.v_m_s * cos_e + k_x * e_x
        w_c = ref.w_rad_s + ref.v_m_s * (k_y * e_y + k_th * sin_e)
        r_m, l_m = model.wheel_radius, model.half_track
        right_speed = (v + l_m * w) / r_m
        left_speed = (v - l_m * w) / r_m
        if config == 'c':
            e_x_dot = w * e_y - v + ref.v_m_s * cos_e
            e_y_dot = -w * e_x - model_offset * w + ref.v_m_s * sin_e
            e_th_dot = ref.w_rad_s - w
            v_c_dot = (ref.v_dot_m_s2 * cos_e - ref.v_m_s * sin_e * e_th_dot + k_x * e_x_dot)
            w_c_dot = (ref.w_dot_rad_s2 + ref.v_dot_m_s2 * (k_y * e_y + k_th * sin_e)
                       + ref.v_m_s * (k_y * e_y_dot + k_th * cos_e * e_th_dot))
            m, a = model.mass, model.com_offset
            accel_v = v_c_dot + dynamic.k_p_v_1_s * (v_c - v)
            accel_w = w_c_dot + dynamic.k_p_w_1_s * (w_c - w)
            force = m * accel_v - m * a * w * w
            moment = (model.inertia + m * a * a) * accel_w + m * a * v * w
            turn = moment / l_m
            tau_r = r_m * (force + turn) / 2.0 + model.friction(right_speed)
            tau_l = r_m * (force - turn) / 2.0 + model.friction(left_speed)
            duty_r, sat_r = model.duty_for_torque(tau_r, right_speed)
            duty_l, sat_l = model.duty_for_torque(tau_l, left_speed)
        else:
            right_cmd = (v_c + l_m * w_c) / r_m
            left_cmd = (v_c - l_m * w_c) / r_m
            duty_r, sat_r = model.duty_for_torque(model.friction(right_cmd), right_cmd)
            duty_l, sat_l = model.duty_for_torque(model.friction(left_cmd), left_cmd)
            tau_r = model.torque_per_volt * (model.voltage(duty_r) - model.back_emf
                                             * right_speed)
            tau_l = model.torque_per_volt * (model.voltage(duty_l) - model.back_emf
                                             * left_speed)
        out['e_x'][k], out['e_y'][k], out['e_theta'][k] = e_x, e_y, e_th
        out['tau_right'][k], out['tau_left'][k] = tau_r, tau_l
        saturated_log[k] = sat_r | sat_l
        # Plant: duty held over the period, RK4 sub-steps (plant.py's equations).
        tau0_r = plant.torque_per_volt * plant.voltage(duty_r)
        tau0_l = plant.torque_per_volt * plant.voltage(duty_l)
        before = state
        for _ in range(substeps):
            state = _rk4(constants, state, tau0_r, tau0_l, h)
        # The mean drive torque over the period (plant.py's: back-EMF is linear in speed).
        along = (state[5] - before[5]) * constants.inv_r / dt
        turn = constants.track_over_r * (state[2] - before[2]) / dt
        out['tau_right_delivered'][k] = tau0_r - constants.slope * (along + turn)
        out['tau_left_delivered'][k] = tau0_l - constants.slope * (along - turn)
    return BatchResult(np.arange(steps) * dt, saturated=saturated_log, **out)


def _simulate_compiled(trajectory: Trajectory, plant: BatchModel, model: BatchModel, config: str,
                       offset: np.ndarray, kanayama: KanayamaGains, dynamic: DynamicGains,
                       starts_p: np.ndarray, dt: float, steps: int,
                       substeps: int) -> BatchResult:
    from wmr_sim import compiled    # numba is imported (and the kernel compiled) only here

    # Equal wheels, no current limit or battery sag (BatchModel has none).
    plants = compiled.plant_rows(
        r_right=plant.wheel_radius, r_left=plant.wheel_radius, half_track=plant.half_track,
        mass=plant.mass, com=plant.com_offset,
        inertia_p=plant.inertia + plant.mass * plant.com_offset ** 2, viscous=plant.viscous,
        coulomb=plant.coulomb, coulomb_speed=plant.coulomb_speed, gain=plant.torque_per_volt,
        emf=plant.back_emf, max_torque=np.inf, battery=plant.battery, battery_resistance=0.0,
        resistance=1.0, deadband=plant.deadband, max_duty=plant.max_duty)
    controllers = compiled.controller_rows(
        radius=model.wheel_radius, half_track=model.half_track, mass=model.mass,
        com=model.com_offset, inertia_p=model.inertia + model.mass * model.com_offset ** 2,
        viscous=model.viscous, coulomb=model.coulomb, coulomb_speed=model.coulomb_speed,
        gain=model.torque_per_volt, emf=model.back_emf, battery=model.battery,
        deadband=model.deadband, max_duty=model.max_duty, max_torque=np.inf,
        torque_limit=np.inf, offset=offset)
    out = compiled.run_many(plants, controllers, compiled.reference_table(trajectory, steps, dt),
                            config, kanayama, dynamic, starts_p, dt, substeps)
    # (N, steps, column) -> one (steps, N) view per signal.
    signals = {name: out[:, :, column].T for column, name in enumerate(
        ('e_x', 'e_y', 'e_theta', 'tau_right', 'tau_left', 'saturated', 'tau_right_delivered',
         'tau_left_delivered'))}
    signals['saturated'] = signals['saturated'] != 0.0
    return BatchResult(np.arange(steps) * dt, **signals)


class _PlantConstants:
    """The plant's parameters combined once, for the integrator's inner loop."""

    def __init__(self, plant: BatchModel):
        self.inv_r = 1.0 / plant.wheel_radius
        self.track_over_r = plant.half_track / plant.wheel_radius
        self.slope = plant.torque_per_volt * plant.back_emf
        self.damping = self.slope + plant.viscous
        self.a = plant.com_offset
        self.ma = plant.mass * plant.com_offset
        self.inv_mr = 1.0 / (plant.mass * plant.wheel_radius)
        self.inv_inertia_p = 1.0 / (plant.inertia + plant.mass * plant.com_offset ** 2)
        has_coulomb = plant.coulomb != 0.0
        self.coulomb = plant.coulomb if has_coulomb.any() else None
        self.inv_coulomb_speed = 1.0 / plant.coulomb_speed


def _rates(c: _PlantConstants, state: np.ndarray, tau0_r, tau0_l) -> np.ndarray:
    """dx/dt, shape (6, N), for states (x, y, theta, v, w, s) stacked as rows (plant.py)."""
    th, v, w = state[2], state[3], state[4]
    straight = v * c.inv_r
    turning = c.track_over_r * w
    right, left = straight + turning, straight - turning
    tau_r = tau0_r - c.damping * right
    tau_l = tau0_l - c.damping * left
    if c.coulomb is not None:
        tau_r = tau_r - c.coulomb * np.tanh(right * c.inv_coulomb_speed)
        tau_l = tau_l - c.coulomb * np.tanh(left * c.inv_coulomb_speed)
    out = np.empty_like(state)
    np.multiply(v, np.cos(th), out=out[0])
    np.multiply(v, np.sin(th), out=out[1])
    out[2] = w
    out[3] = c.a * w * w + (tau_r + tau_l) * c.inv_mr
    out[4] = (c.track_over_r * (tau_r - tau_l) - c.ma * v * w) * c.inv_inertia_p
    out[5] = v
    return out


def _rk4(c: _PlantConstants, state: np.ndarray, tau0_r, tau0_l, h: float) -> np.ndarray:
    k1 = _rates(c, state, tau0_r, tau0_l)
    k2 = _rates(c, state + (0.5 * h) * k1, tau0_r, tau0_l)
    k3 = _rates(c, state + (0.5 * h) * k2, tau0_r, tau0_l)
    k4 = _rates(c, state + h * k3, tau0_r, tau0_l)
    return state + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


__all__ = ['BatchModel', 'BatchResult', 'simulate_batch']
