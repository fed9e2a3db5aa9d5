"""A brushed DC gearmotor behind an H-bridge driver, one per wheel.

The armature inductance is neglected (L/R is about a millisecond, far below the mechanical
time constants), so the motor is algebraic: for a duty ``u`` in [-1, 1] and a wheel speed
``phi_dot`` the torque at the wheel is

    V   = V_batt * deadband(saturate(u))
    tau = eta * N * k_t * (V - N * k_e * phi_dot) / R_a

Default values: a Pololu 37D 12 V gearmotor, 50:1 metal gearbox (item 4753, with a 64 CPR
encoder), from the figures on its product page: 200 rpm and 0.2 A at no load, 5.5 A and
21 kg cm (2.06 N m) at stall, all at 12 V. From those:
  R_a = 12 V / 5.5 A = 2.18 ohm;
  k_e = (12 V - 0.2 A * 2.18 ohm) / (200 rpm * 50) = 0.01104 V s/rad at the motor shaft,
  k_t = k_e (SI units, ideal motor);
  eta = 2.06 N m / (50 * 0.01104 N m/A * 5.5 A) = 0.68, the gearbox efficiency that makes
  the stall torque come out right.
Check them against your own motor (or identify them from a recorded run).
"""

from dataclasses import dataclass
import math
from typing import Tuple

from wmr_control.core.validation import check_non_negative, check_positive, check_range
from wmr_control.errors import InvalidParameterError


@dataclass(frozen=True)
class MotorParams:
    """Per-wheel motor and driver parameters, SI units."""

    armature_resistance_ohm: float = 2.18
    torque_constant_N_m_per_A: float = 0.01104       # at the motor shaft
    back_emf_constant_V_s_per_rad: float = 0.01104   # at the motor shaft
    gear_ratio: float = 50.0                         # motor turns per wheel turn
    gearbox_efficiency: float = 0.68                 # in (0, 1]
    battery_voltage_V: float = 12.0
    deadband_duty: float = 0.0                       # |duty| at or below this gives 0 V
    max_duty: float = 1.0                            # the driver saturates here
    max_current_A: float = 0.0                       # the driver's limit per motor; 0: none
    # Internal and wiring resistance: the battery sags by it times the motors' total current.
    battery_resistance_ohm: float = 0.0

    def __post_init__(self):
        owner = 'MotorParams'
        check_positive(owner, 'armature_resistance_ohm', self.armature_resistance_ohm)
        check_positive(owner, 'torque_constant_N_m_per_A', self.torque_constant_N_m_per_A)
        check_positive(owner, 'back_emf_constant_V_s_per_rad',
                       self.back_emf_constant_V_s_per_rad)
        check_positive(owner, 'gear_ratio', self.gear_ratio)
        check_range(owner, 'gearbox_efficiency', self.gearbox_efficiency, 0.0, 1.0,
                    low_open=True)
        check_positive(owner, 'battery_voltage_V', self.battery_voltage_V)
        check_range(owner, 'max_duty', self.max_duty, 0.0, 1.0, low_open=True)
        check_range(owner, 'deadband_duty', self.deadband_duty, 0.0, self.max_duty,
                    high_open=True)
        check_non_negative(owner, 'deadband_duty', self.deadband_duty)
        check_non_negative(owner, 'max_current_A', self.max_current_A)
        check_non_negative(owner, 'battery_resistance_ohm', self.battery_resistance_ohm)

    @property
    def max_torque_N_m(self) -> float:
        """Wheel torque at the current limit, eta N k_t I_max (infinite without a limit)."""
        if self.max_current_A == 0.0:
            return math.inf
        return (self.gearbox_efficiency * self.gear_ratio * self.torque_constant_N_m_per_A
                * self.max_current_A)

    @property
    def torque_per_volt_N_m_per_V(self) -> float:
        """Wheel torque per armature volt at standstill: eta N k_t / R_a."""
        return (self.gearbox_efficiency * self.gear_ratio * self.torque_constant_N_m_per_A
                / self.armature_resistance_ohm)

    @property
    def wheel_back_emf_V_s_per_rad(self) -> float:
        """Back-EMF per rad/s of the wheel: N k_e."""
        return self.gear_ratio * self.back_emf_constant_V_s_per_rad

    @property
    def no_load_speed_rad_s(self) -> float:
        """Wheel speed at full duty and no load."""
        return self.max_duty * self.battery_voltage_V / self.wheel_back_emf_V_s_per_rad

    @property
    def stall_torque_N_m(self) -> float:
        """Wheel torque at full duty and standstill."""
        return self.torque_per_volt_N_m_per_V * self.max_duty * self.battery_voltage_V


class DcMotor:
    """Forward and inverse model of one motor and its driver channel.

    The inverse gives the duty that produces a wanted torque at a given wheel speed; it
    compensates the dead band, so ``torque(duty_for_torque(tau, w), w) == tau`` whenever the
    duty needed is within ``max_duty``.
    """

    def __init__(self, params: MotorParams):
        self.params = params
        # Cached floats: these sit on the simulator's hot path.
        self._gain = params.torque_per_volt_N_m_per_V
        self._emf = params.wheel_back_emf_V_s_per_rad
        self._vbatt = params.battery_voltage_V
        self._deadband = params.deadband_duty
        self._max_duty = params.max_duty
        self._max_torque = params.max_torque_N_m

    @property
    def battery_voltage_V(self) -> float:
        """The battery voltage the duty map uses [V]."""
        return self._vbatt

    @battery_voltage_V.setter
    def battery_voltage_V(self, volts: float) -> None:
        """Use a measured battery voltage (it sags under load and as it discharges)."""
        if not (math.isfinite(volts) and volts > 0.0):
            raise InvalidParameterError(f'battery voltage must be a positive number of volts, '
                                        f'got {volts!r}')
        self._vbatt = float(volts)

    def voltage_V(self, duty: float) -> float:
        """Armature voltage the driver applies for ``duty`` (saturated, dead band applied)."""
        duty = min(max(duty, -self._max_duty), self._max_duty)
        magnitude = abs(duty)
        if magnitude <= self._deadband:
            return 0.0
        span = self._max_duty - self._deadband
        scaled = self._max_duty * (magnitude - self._deadband) / span
        return math.copysign(scaled * self._vbatt, duty)

    def torque_N_m(self, duty: float, wheel_speed_rad_s: float) -> float:
        """Torque at the wheel for ``duty`` at ``wheel_speed_rad_s`` (current-limited)."""
        torque = self._gain * (self.voltage_V(duty) - self._emf * wheel_speed_rad_s)
        return min(max(torque, -self._max_torque), self._max_torque)

    def duty_for_voltage(self, voltage_V: float) -> Tuple[float, bool]:
        """Duty that applies ``voltage_V``, and whether it had to be saturated."""
        if voltage_V == 0.0:
            return 0.0, False
        scaled = abs(voltage_V) / self._vbatt
        saturated = scaled > self._max_duty
        scaled = min(scaled, self._max_duty)
        magnitude = self._deadband + scaled * (self._max_duty - self._deadband) / self._max_duty
        return math.copysign(magnitude, voltage_V), saturated

    def duty_for_torque(self, torque_N_m: float,
                        wheel_speed_rad_s: float) -> Tuple[float, bool]:
        """Duty that gives ``torque_N_m`` at ``wheel_speed_rad_s``, and whether it saturated.

        The torque is first held to the current limit: |V duty - k_e w| / R <= I_max, and
        cutting it counts as saturation.
        """
        limited = min(max(torque_N_m, -self._max_torque), self._max_torque)
        duty, saturated = self.duty_for_voltage(limited / self._gain
                                                + self._emf * wheel_speed_rad_s)
        return duty, saturated or limited != torque_N_m
