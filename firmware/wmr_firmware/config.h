/* Build-time configuration of the firmware: motor driver, pins, encoder decoding, defaults.
 *
 * In the Arduino IDE, edit the #defines below; with make, `make DRIVER=TB6612 ENCODER=X4`.
 * Which driver for which motor: by the motor's stall current (firmware/README.md). The
 * default Pololu 37D 12 V draws 5.5 A at stall, so the default is a PWM+DIR board rated
 * above that (Cytron MD10C: 13 A continuous, or one channel each of an MDD10A).
 */
#ifndef WMR_CONFIG_H
#define WMR_CONFIG_H

#define WMR_DRIVER_TB6612 0   /* Toshiba TB6612FNG: 1.2 A continuous, 3.2 A peak */
#define WMR_DRIVER_L298N 1    /* ST L298N: 2 A per channel, ~2 V drop */
#define WMR_DRIVER_PWM_DIR 2  /* Cytron MD10C / MDD10A and other PWM+DIR boards: 10-13 A */
#ifndef WMR_DRIVER
#define WMR_DRIVER WMR_DRIVER_PWM_DIR
#endif

/* Encoder decoding: X2 counts both edges of channel A (1600 counts per wheel turn with the
 * Pololu 37D's 64 CPR encoder behind 50:1), X4 both edges of both channels (3200). */
#define WMR_ENCODER_X2 2
#define WMR_ENCODER_X4 4
#ifndef WMR_ENCODER
#define WMR_ENCODER WMR_ENCODER_X2
#endif

/* PWM: Timer1 in fast PWM mode with TOP = ICR1 = 799, no prescaler: 16 MHz / 800 = 20 kHz
 * (above hearing), 800 steps (9.6 bits). Timer0 stays Arduino's, so millis() and micros()
 * are untouched. The outputs are OC1A = pin 9 and OC1B = pin 10. */
#define WMR_PWM_TOP 799
#define WMR_PWM_HZ 20000

/* Pins, as Arduino numbers and as the AVR port bits the firmware writes directly.
 *   left  PWM  9 = PB1 (OC1A)   left  IN1/DIR 7 = PD7   left  IN2 8 = PB0
 *   right PWM 10 = PB2 (OC1B)   right IN1/DIR 12 = PB4  right IN2 11 = PB3
 *   TB6612 STBY 4 = PD4
 *   encoders: left A 2 = PD2 (INT0), left B A0 = PC0 (PCINT8),
 *             right A 3 = PD3 (INT1), right B A1 = PC1 (PCINT9) */
#define PIN_LEFT_PWM 9
#define PIN_RIGHT_PWM 10
#define PIN_LEFT_IN1 7
#define PIN_LEFT_IN2 8
#define PIN_RIGHT_IN1 12
#define PIN_RIGHT_IN2 11
#define PIN_STANDBY 4
#define PIN_LEFT_ENC_A 2
#define PIN_LEFT_ENC_B 14
#define PIN_RIGHT_ENC_A 3
#define PIN_RIGHT_ENC_B 15

/* Battery voltage, optional (off by default; `make BATTERY=1`, or set WMR_BATTERY to 1): A2
 * reads the battery through a divider, R1 from the battery to A2 and R2 from A2 to ground:
 * V = ADC / 1024 * 5 V * (R1 + R2) / R2. The default 20 k / 10 k reads up to 15 V; the
 * reading goes out in every telemetry frame (battery_mv, 0 when off), and the host's dynamic
 * controller maps torque to duty with it, so the robot keeps its tracking as the battery
 * sags. */
#ifndef WMR_BATTERY
#define WMR_BATTERY 0
#endif
#define WMR_BATTERY_CHANNEL 2
#define WMR_BATTERY_DIVIDER_X1000 3000   /* (R1 + R2) / R2, times 1000 */

#define WMR_BAUD 115200
#define WMR_TELEMETRY_HZ_DEFAULT 100
#define WMR_TELEMETRY_HZ_MAX 250       /* a telemetry frame is 35 bytes: 3 ms at 115200 baud */
#define WMR_WATCHDOG_MS_DEFAULT 200
#define WMR_WATCHDOG_MS_MIN 20
#define WMR_WATCHDOG_MS_MAX 1000

/* Motor output, run by the 1 kHz tick: duty changes by at most WMR_SLEW_PER_MS (in 1/10000)
 * per millisecond, so full scale takes 10 ms; a reversal passes through zero and holds the
 * stop state for WMR_DEAD_TIME_MS before the direction pins change. A watchdog trip or an
 * e-stop skips the slew: the output goes to zero at once. */
#define WMR_SLEW_PER_MS 1000
#define WMR_DEAD_TIME_MS 2
/* What zero duty does: 0 = coast (outputs open; not possible on PWM+DIR boards, which
 * always brake), 1 = brake (outputs shorted). The host can change it (SET_STOP_MODE). */
#define WMR_STOP_MODE_DEFAULT 1

/* Input and replies per loop pass: at most this many received bytes are decoded per pass,
 * and replies (PONG, HELLO, NACK) are limited to a burst of WMR_REPLY_BURST, refilled one
 * every WMR_REPLY_PERIOD_MS, so a flood can neither starve the loop nor crowd out the
 * telemetry. */
#define WMR_RX_BYTES_PER_PASS 16
#define WMR_REPLY_BURST 4
#define WMR_REPLY_PERIOD_MS 10

#endif
