/* Build-time configuration of the firmware: motor driver, pins, defaults.
 * Choose the driver with -DWMR_DRIVER=WMR_DRIVER_L298N (make DRIVER=L298N). */
#ifndef WMR_CONFIG_H
#define WMR_CONFIG_H

#define WMR_DRIVER_TB6612 0
#define WMR_DRIVER_L298N 1
#ifndef WMR_DRIVER
#define WMR_DRIVER WMR_DRIVER_TB6612
#endif

/* PWM on pins 5 and 6 (Timer0, about 976 Hz). Direction on two pins per motor. */
#define PIN_LEFT_PWM 5     /* TB6612 PWMA / L298N ENA */
#define PIN_RIGHT_PWM 6    /* TB6612 PWMB / L298N ENB */
#define PIN_LEFT_IN1 7     /* TB6612 AIN1 / L298N IN1 */
#define PIN_LEFT_IN2 8     /* TB6612 AIN2 / L298N IN2 */
#define PIN_RIGHT_IN1 9    /* TB6612 BIN1 / L298N IN3 */
#define PIN_RIGHT_IN2 10   /* TB6612 BIN2 / L298N IN4 */
#if WMR_DRIVER == WMR_DRIVER_TB6612
#define PIN_STANDBY 4      /* TB6612 STBY: high = driver enabled */
#endif

/* Encoders: channel A on the external interrupt pins, channel B on analog pins used as
 * digital inputs. Both edges of A are counted (x2): 1600 counts per wheel turn with the
 * Pololu 37D's 64 CPR encoder behind its 50:1 gearbox. */
#define PIN_LEFT_ENC_A 2   /* INT0 */
#define PIN_LEFT_ENC_B 14  /* A0 */
#define PIN_RIGHT_ENC_A 3  /* INT1 */
#define PIN_RIGHT_ENC_B 15 /* A1 */

#define WMR_BAUD 115200
#define WMR_TELEMETRY_HZ_DEFAULT 100
#define WMR_WATCHDOG_MS_DEFAULT 200
#define WMR_TELEMETRY_HZ_MAX 500

#endif
