"""Bring-up: the wiring found from single-wheel pulses, undone by serial_bridge's parameters.

The pure diagnosis over every wiring a robot can have; the `bringup` command on the
simulated robot, miswired each way (and on a robot the model does not know); the bridge
driving a miswired robot with what bringup wrote.
"""

import itertools
import math
import re
import subprocess
import sys

import numpy as np
import pytest
from rclpy.parameter import Parameter
import yaml

from conftest import REPO
from wmr_control.core.motor import MotorParams
from wmr_control.core.wiring import diagnose, no_load_speed_rad_s, Pulse, WHEELS, Wiring, \
    WIRING_FIELDS

#: Every wiring a robot can have: the six yes-or-no of Wiring.
EVERY_WIRING = [Wiring(**dict(zip(WIRING_FIELDS, values)))
                for values in itertools.product((False, True), repeat=len(WIRING_FIELDS))]


def test_the_bridge_mapping_undoes_every_wiring():
    """Wheel duties through the mapping, then through the robot's wires: the wheels' own."""
    rng = np.random.default_rng(7)
    for wiring in EVERY_WIRING:
        left, right = rng.uniform(-1.0, 1.0, 2)
        channels = wiring.channel_duties(left, right)
        # The robot's wires: the left channel drives the right wheel if the motors are
        # swapped, a reversed motor turns its wheel against its channel's duty.
        wheel_of = {'left': 'right', 'right': 'left'} if wiring.motors_swapped else \
            {'left': 'left', 'right': 'right'}
        turned = {}
        for channel, duty in zip(WHEELS, channels):
            wheel = wheel_of[channel]
            turned[wheel] = -duty if getattr(wiring, f'{wheel}_motor_reversed') else duty
        assert (turned['left'], turned['right']) == pytest.approx((left, right))
        assert wiring.wheel_duties(*channels) == pytest.approx((left, right))
        # Each wheel's encoder: counts up forwards unless reversed, on its channel.
        counts = {'left': 120, 'right': -45}
        raw = {wheel: -count if getattr(wiring, f'{wheel}_encoder_reversed') else count
               for wheel, count in counts.items()}
        channel_counts = (raw['right'], raw['left']) if wiring.encoders_swapped else \
            (raw['left'], raw['right'])
        assert wiring.wheel_counts(*channel_counts) == (120, -45)


def _pulses_of(wiring: Wiring, counts_per_rev: int, motor: MotorParams, coupling=0.15,
               dead=None):
    """Give the pulses a robot wired so would give: each channel both ways, on the ground.

    The wheel driven turns at 0.85 of its no-load speed; the other turns ``coupling`` as
    far the other way (the robot pivots); ``dead``: that wheel's encoder gives nothing.
    """
    pulses = []
    for channel, sign in itertools.product(WHEELS, (1, -1)):
        wheel = ({'left': 'right', 'right': 'left'} if wiring.motors_swapped else
                 {'left': 'left', 'right': 'right'})[channel]
        direction = sign * (-1 if getattr(wiring, f'{wheel}_motor_reversed') else 1)
        speed = 0.85 * no_load_speed_rad_s(motor, 0.35, 0.0) * counts_per_rev / (2 * math.pi)
        other = 'left' if wheel == 'right' else 'right'
        wheel_counts = {wheel: direction * speed * 0.4, other: -direction * coupling * speed * 0.4}
        wheel_speed = {wheel: direction * speed, other: -direction * coupling * speed}
        raw = {}
        for name in WHEELS:
            flip = -1 if getattr(wiring, f'{name}_encoder_reversed') else 1
            live = 0.0 if name == dead else 1.0
            raw[name] = (flip * live * wheel_counts[name], flip * live * wheel_speed[name])
        order = ('right', 'left') if wiring.encoders_swapped else ('left', 'right')
        pulses.append(Pulse(channel, sign * 0.35, 0.4,
                            tuple(int(raw[name][0]) for name in order),
                            tuple(raw[name][1] for name in order), (wheel, direction), 0.03))
    return pulses


@pytest.mark.parametrize('wiring', EVERY_WIRING, ids=lambda wiring: '-'.join(
    name for name in WIRING_FIELDS if getattr(wiring, name)) or 'as-named')
def test_the_diagnosis_finds_every_wiring_and_names_each_fault(wiring):
    motor = MotorParams()
    diagnosis = diagnose(_pulses_of(wiring, 1600, motor), 1600, motor)
    assert diagnosis.wiring == wiring
    assert diagnosis.counts_per_rev == 1600
    named = {(finding.wheel, finding.fault) for finding in diagnosis.findings}
    expected = {(None, name) for name in ('motors_swapped', 'encoders_swapped')
                if getattr(wiring, name)}
    expected |= {(wheel, f'{part}_reversed') for wheel in WHEELS for part in ('motor', 'encoder')
                 if getattr(wiring, f'{wheel}_{part}_reversed')}
    assert named == expected
    assert diagnosis.fixable and diagnosis.passed == wiring.identity


@pytest.mark.parametrize('factor, corrected', [(2.0, 3200), (4.0, 6400), (0.5, 800), (1.0, 1600)])
def test_counts_per_turn_off_by_a_decoding_is_corrected(factor, corrected):
    """The encoders count ``factor`` times what 1600 per turn would: x2/x4 decoding."""
    motor = MotorParams()
    pulses = _pulses_of(Wiring(), int(1600 * factor), motor)
    diagnosis = diagnose(pulses, 1600, motor)
    assert diagnosis.counts_per_rev == corrected
    assert diagnosis.fixable and diagnosis.passed == (factor == 1.0)


def test_a_dead_encoder_is_named_not_taken_for_the_other_wheels():
    """On the ground the other wheel turns a sixth as far: its encoder's counts are not it."""
    motor = MotorParams()
    diagnosis = diagnose(_pulses_of(Wiring(), 1600, motor, dead='left'), 1600, motor)
    assert [(finding.wheel, finding.fault) for finding in diagnosis.findings] == \
        [('left', 'encoder_dead')]
    assert not diagnosis.fixable
    assert 'no encoder counted' in diagnosis.findings[0].line()


def test_a_motor_that_turns_nothing_is_named():
    motor = MotorParams()
    pulses = [pulse if pulse.channel == 'left' else Pulse(
        pulse.channel, pulse.duty, pulse.seconds, (0, 0), (0.0, 0.0), None)
        for pulse in _pulses_of(Wiring(), 1600, motor)]
    diagnosis = diagnose(pulses, 1600, motor)
    assert [finding.fault for finding in diagnosis.findings] == ['motor_dead']
    assert 'right motor channel' in diagnosis.findings[0].message and not diagnosis.fixable


def _bringup(*arguments, stdin=''):
    return subprocess.run([sys.executable, '-m', 'wmr_control.cli.bringup', *arguments],
                          cwd=REPO, capture_output=True, text=True, timeout=120, input=stdin)


#: A simulated robot of each fault, alone and together: what bringup must write (None: it
#: must refuse, naming the fault).
SIM_FAULTS = [
    ([], Wiring(), 1600),
    (['motor_reversed:left'], Wiring(left_motor_reversed=True), 1600),
    (['encoder_reversed:right'], Wiring(right_encoder_reversed=True), 1600),
    (['motors_swapped'], Wiring(motors_swapped=True), 1600),
    (['encoders_swapped'], Wiring(encoders_swapped=True), 1600),
    (['motors_swapped', 'encoders_swapped', 'motor_reversed:right'],
     Wiring(motors_swapped=True, encoders_swapped=True, right_motor_reversed=True), 1600),
    (['counts_doubled:left', 'counts_doubled:right'], Wiring(), 3200),
    (['encoder_dead:left'], None, 'left wheel: it turned'),
    (['counts_doubled:right'], None, 'the encoders count differently'),
]


@pytest.mark.parametrize('faults, wiring, expected', SIM_FAULTS,
                         ids=lambda value: '+'.join(value) if isinstance(value, list) else '')
def test_bringup_on_the_simulated_robot_names_each_fault_and_writes_the_fix(
        tmp_path, faults, wiring, expected):
    out = tmp_path / 'bringup.yaml'
    result = _bringup('--backend', 'sim', '--write', str(out),
                      *[argument for fault in faults for argument in ('--fault', fault)])
    truly = re.search(r'truly turned ([0-9.]+) turns', result.stderr)
    assert truly and float(truly.group(1)) <= 2.0            # no wheel more than 2 turns
    if wiring is None:
        assert result.returncode == 1, result.stderr
        assert expected in result.stderr and not out.exists()
        return
    assert result.returncode == 0, result.stderr
    written = yaml.safe_load(out.read_text())
    section = written['/**/serial_bridge']['ros__parameters']
    assert section['wiring'] == {name: getattr(wiring, name) for name in WIRING_FIELDS}
    assert section['encoder']['counts_per_rev'] == expected
    assert written['/**']['ros__parameters']['robot']['mass'] == 10.0    # the robot's, kept
    assert ('passes' if not faults else 'checked again') in result.stderr


def test_bringup_passes_a_robot_the_model_does_not_know_and_finds_its_fault(tmp_path):
    """Mass and inertia 25 % over, a 6 % dead band and friction the model lacks."""
    plant = tmp_path / 'robot.yaml'
    plant.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        'robot': {'mass': 12.5, 'inertia': 6.25, 'viscous_friction': 0.02,
                  'coulomb_friction': 0.05},
        'motor': {'deadband': 0.06}}}}))
    healthy = _bringup('--backend', 'sim', '--plant-params', str(plant),
                       '--write', str(tmp_path / 'a.yaml'))
    assert healthy.returncode == 0 and 'passes' in healthy.stderr, healthy.stderr
    miswired = _bringup('--backend', 'sim', '--plant-params', str(plant), '--fault',
                        'motor_reversed:right', '--write', str(tmp_path / 'b.yaml'))
    assert miswired.returncode == 0, miswired.stderr
    assert 'right wheel: a forward duty turns it backwards' in miswired.stderr
    # Where each wheel starts: past the dead band, and the friction the model lacks.
    line = next(line for line in healthy.stderr.splitlines() if 'start at duty' in line)
    starts = [float(value) for value in re.findall(r'the (?:left|right) at ([0-9.]+)', line)]
    assert len(starts) == 2 and all(0.06 <= start <= 0.12 for start in starts), line


@pytest.mark.parametrize('arguments, named', [
    (['--backend', 'sim', '--fault', 'motor_backwards:left'], 'the kind must be one of'),
    (['--backend', 'sim', '--fault', 'motor_reversed'], 'needs its wheel'),
    (['--fault', 'motors_swapped', '--yes', '--port', '/nonexistent'], 'need --backend sim'),
    (['--yes', '--port', '/nonexistent/tty', '--connect-timeout', '0.5'],
     'no answer from the firmware on /nonexistent/tty'),
])
def test_bringup_refuses_in_one_line_and_exits_2(arguments, named):
    result = _bringup(*arguments)
    assert result.returncode == 2, result.stderr
    assert named in result.stderr and 'Traceback' not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_the_bridge_with_what_bringup_wrote_drives_a_miswired_robot_straight(ros_domain,
                                                                             tmp_path):
    """serial_bridge's wiring.* from bringup: the miswired plant goes forward, no fault.

    Without them the same robot trips the supervisor (a wheel against its duty).
    """
    from std_msgs.msg import Float64MultiArray
    from ros_helpers import RosHarness
    from test_serial_link import Firmware
    from wmr_control.cli.pipeline import load_params_file
    from wmr_control.io import protocol
    from wmr_control.nodes.serial_bridge import SerialBridge
    from wmr_sim.plant import EncoderParams, Plant, PlantParams, WiringFault
    faults = ['motors_swapped', 'encoders_swapped', 'motor_reversed:left',
              'encoder_reversed:left']
    out = tmp_path / 'bringup.yaml'
    result = _bringup('--backend', 'sim', '--write', str(out),
                      *[argument for fault in faults for argument in ('--fault', fault)])
    assert result.returncode == 0, result.stderr
    written = load_params_file(str(out))['serial_bridge']
    for corrected in (True, False):
        ros = RosHarness(ros_domain)
        try:
            overrides = [Parameter(name, value=value) for name, value in written.items()
                         if corrected] + [Parameter('port', value='/nonexistent/tty'),
                                          Parameter('reconnect_period', value=60.0)]
            node = ros.add(SerialBridge(context=ros.context, parameter_overrides=overrides))
            sent = []
            node.link.send_duty = sent.append
            firmware = Firmware(node)
            firmware.connect(1)
            plant = Plant(PlantParams(), encoder=EncoderParams(1600), faults=[
                WiringFault(*(fault.split(':') + ['left'])[:2]) for fault in faults])
            for _ in range(150):
                node.wheel_duty_callback(Float64MultiArray(data=[0.5, 0.5]))
                last = sent[-1]
                plant.step(0.01, last.right / protocol.DUTY_SCALE,
                           last.left / protocol.DUTY_SCALE)
                right, left = plant.encoder_ticks()
                firmware.seq = (firmware.seq + 1) & 0xFF
                firmware.micros += 10_000
                firmware.feed(protocol.Telemetry(
                    firmware.seq, micros=firmware.micros, left_count=left, right_count=right,
                    left_duty=last.left, right_duty=last.right))
            if corrected:
                assert node.fault is None
                x, y, theta = plant.pose_p
                assert x > 0.2 and abs(theta) < 1e-6                # forwards, straight
                assert node.odometry.x == pytest.approx(x, abs=1e-3)  # the odometry agrees
            else:
                assert node.fault is not None
        finally:
            ros.close()


def test_the_wiring_picture_is_what_its_description_draws_and_its_pins_are_the_firmwares(
        tmp_path):
    """docs/figures/wiring.svg comes from firmware/wiring.yaml; each Uno pin is config.h's."""
    description = yaml.safe_load((REPO / 'firmware' / 'wiring.yaml').read_text())
    config = (REPO / 'firmware' / 'wmr_firmware' / 'config.h').read_text()
    defines = dict(re.findall(r'#define (PIN_\w+) (\d+)', config))
    named = {pin: macro for pin, macro in description['parts']['uno']['right'].items() if macro}
    assert set(named.values()) == {'PIN_LEFT_PWM', 'PIN_LEFT_IN1', 'PIN_RIGHT_PWM',
                                   'PIN_RIGHT_IN1', 'PIN_LEFT_ENC_A', 'PIN_LEFT_ENC_B',
                                   'PIN_RIGHT_ENC_A', 'PIN_RIGHT_ENC_B'}
    for pin, macro in named.items():
        number = int(pin[1:]) + (14 if pin.startswith('A') else 0)     # A0 is pin 14
        assert int(defines[macro]) == number, (pin, macro)
    # Every wire ends at a pin the description gives its part.
    for start, end, _ in description['wires']:
        for reference in (start, end):
            part, _, pin = reference.partition('.')
            sides = description['parts'][part]
            assert any(pin in (sides.get(side) or ()) for side in ('left', 'right')), reference
    drawn = tmp_path / 'wiring.svg'
    result = subprocess.run([sys.executable, 'tools/draw_wiring.py', '--out', str(drawn)],
                            cwd=REPO, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert drawn.read_bytes() == (REPO / 'docs' / 'figures' / 'wiring.svg').read_bytes(), \
        'docs/figures/wiring.svg is stale: run python tools/draw_wiring.py'


def test_a_robot_that_sends_no_telemetry_is_said_not_waited_for():
    """The link is up but no frame comes: a LinkError naming it, in bounded time."""
    from wmr_control.cli.bringup import CONFIG, LinkError, robot_values, run

    class Silent:
        battery_V = None

        def drive(self, duty, seconds, until=None):
            return []

        def mark(self):
            pass

        def seen(self, question):
            return None

        def stop(self):
            pass
    with pytest.raises(LinkError, match='sent no telemetry'):
        run(Silent(), robot_values(CONFIG), lambda text: None)
