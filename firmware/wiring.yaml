# The robot's wiring with the default driver: two Cytron MD10C (PWM+DIR), two Pololu 37D
# gearmotors with their Hall encoders, the motor battery (its optional voltage divider to A2
# is in firmware/README.md). The
# picture docs/wiring.svg is drawn from this file by `python tools/draw_wiring.py`;
# test_bringup.py checks each Uno pin here against firmware/wmr_firmware/config.h and the
# picture against what the command draws. firmware/README.md has the other drivers' tables.
#
# parts: a label, where it stands [x, y] (its top left), its pins on each side (top first);
#   an Uno pin names the config.h macro it is (none: a supply pin).
# wires: [from part.pin, to part.pin, colour]: across, up or down, across again (each wire
#   from a part at a channel of its own).
parts:
  uno:
    label: Arduino Uno
    at: [0, 0]
    right:
      D9: PIN_LEFT_PWM
      D7: PIN_LEFT_IN1
      D10: PIN_RIGHT_PWM
      D12: PIN_RIGHT_IN1
      D2: PIN_LEFT_ENC_A
      A0: PIN_LEFT_ENC_B
      D3: PIN_RIGHT_ENC_A
      A1: PIN_RIGHT_ENC_B
      5V:
      GND:
  left_driver:
    label: 'MD10C, left'
    at: [9, 1]
    left: [PWM, DIR, GND]
    right: [MA, MB, POWER+, POWER-]
  right_driver:
    label: 'MD10C, right'
    at: [9, -4]
    left: [PWM, DIR, GND]
    right: [MA, MB, POWER+, POWER-]
  left_encoder:
    label: 'left encoder (37D)'
    at: [9, -9]
    left: [A yellow, B white, VCC blue, GND green]
  right_encoder:
    label: 'right encoder (37D)'
    at: [9, -14]
    left: [A yellow, B white, VCC blue, GND green]
  left_motor:
    label: 'left motor'
    at: [17, 1]
    left: [red, black]
  right_motor:
    label: 'right motor'
    at: [17, -4]
    left: [red, black]
  battery:
    label: '12 V battery'
    at: [17, -9]
    left: [+, '-']
wires:
  - [uno.D9, left_driver.PWM, orange]
  - [uno.D7, left_driver.DIR, gold]
  - [uno.D10, right_driver.PWM, orange]
  - [uno.D12, right_driver.DIR, gold]
  - [uno.D2, left_encoder.A yellow, goldenrod]
  - [uno.A0, left_encoder.B white, gray]
  - [uno.D3, right_encoder.A yellow, goldenrod]
  - [uno.A1, right_encoder.B white, gray]
  - [uno.5V, left_encoder.VCC blue, red]
  - [uno.5V, right_encoder.VCC blue, red]
  - [uno.GND, left_driver.GND, black]
  - [uno.GND, right_driver.GND, black]
  - [uno.GND, left_encoder.GND green, black]
  - [uno.GND, right_encoder.GND green, black]
  - [left_driver.MA, left_motor.red, red]
  - [left_driver.MB, left_motor.black, black]
  - [right_driver.MA, right_motor.red, red]
  - [right_driver.MB, right_motor.black, black]
  - [left_driver.POWER+, battery.+, red]
  - [right_driver.POWER+, battery.+, red]
  - [left_driver.POWER-, battery.-, black]
  - [right_driver.POWER-, battery.-, black]
