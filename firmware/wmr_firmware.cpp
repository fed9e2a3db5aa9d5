/* wmr_firmware: the Arduino Uno side of wmr_control (docs/PROTOCOL.md).
 *
 * Applies the signed PWM duty the host sends to two DC motors, counts two quadrature
 * encoders by interrupts, and sends telemetry (counts, microseconds, applied duty, status) at
 * a set rate. Safety: without a valid command for the watchdog timeout (200 ms by default)
 * the motors stop and a status flag says why; an e-stop holds them off until released; the
 * AVR's hardware watchdog resets a hung loop. Malformed frames are counted and dropped.
 */
#include <Arduino.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "config.h"
#include "protocol.h"

static volatile int32_t left_count = 0;
static volatile int32_t right_count = 0;

static wmr_decoder decoder;
static int16_t left_duty = 0, right_duty = 0;   /* applied, 1/10000 */
static uint16_t telemetry_hz = WMR_TELEMETRY_HZ_DEFAULT;
static uint16_t watchdog_ms = WMR_WATCHDOG_MS_DEFAULT;
static uint32_t last_command_ms = 0;
static uint32_t next_telemetry_us = 0;
static uint8_t flags = WMR_FLAG_WATCHDOG;       /* stopped until the first command */
static uint8_t frame_error_seen = 0;
static uint16_t reported_errors = 0;
static uint8_t tx_seq = 0, last_rx_seq = 0;

/* x2 decoding: on each edge of A, B tells the direction. */
static void left_encoder_isr() {
  if (digitalRead(PIN_LEFT_ENC_A) == digitalRead(PIN_LEFT_ENC_B)) left_count--; else left_count++;
}
static void right_encoder_isr() {
  if (digitalRead(PIN_RIGHT_ENC_A) == digitalRead(PIN_RIGHT_ENC_B)) right_count--; else right_count++;
}

static void drive(uint8_t pwm_pin, uint8_t in1, uint8_t in2, int16_t duty) {
  uint16_t magnitude = (uint16_t)(duty < 0 ? -(int32_t)duty : duty);
  if (magnitude > 10000) magnitude = 10000;
  digitalWrite(in1, duty > 0 ? HIGH : LOW);
  digitalWrite(in2, duty < 0 ? HIGH : LOW);
  analogWrite(pwm_pin, (int)((uint32_t)magnitude * 255u / 10000u));
}

static void apply(int16_t left, int16_t right) {
  if (flags & (WMR_FLAG_WATCHDOG | WMR_FLAG_ESTOP)) left = right = 0;
  left_duty = left;
  right_duty = right;
  drive(PIN_LEFT_PWM, PIN_LEFT_IN1, PIN_LEFT_IN2, left);
  drive(PIN_RIGHT_PWM, PIN_RIGHT_IN1, PIN_RIGHT_IN2, right);
}

static void put16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static void put32(uint8_t *p, uint32_t v) { put16(p, (uint16_t)v); put16(p + 2, (uint16_t)(v >> 16)); }
static uint16_t get16(const uint8_t *p) { return (uint16_t)p[0] | ((uint16_t)p[1] << 8); }

static void send(uint8_t type, const uint8_t *body, uint8_t length) {
  uint8_t payload[WMR_MAX_PAYLOAD];
  uint8_t frame[WMR_MAX_FRAME + 1];
  payload[0] = WMR_PROTOCOL_VERSION;
  payload[1] = type;
  payload[2] = tx_seq++;
  memcpy(payload + 3, body, length);
  size_t n = wmr_frame_encode(payload, (size_t)length + 3, frame);
  Serial.write(frame, n);
}

static void send_hello() {
  uint8_t body[6];
  body[0] = WMR_PROTOCOL_VERSION;
  put16(body + 1, telemetry_hz);
  put16(body + 3, watchdog_ms);
  body[5] = WMR_DRIVER;
  send(WMR_HELLO, body, sizeof(body));
}

static void send_telemetry(uint32_t now_us) {
  uint8_t body[20];
  int32_t left, right;
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
    left = left_count;
    right = right_count;
  }
  uint8_t status = flags;
  if (frame_error_seen || decoder.errors != reported_errors) status |= WMR_FLAG_FRAME_ERROR;
  frame_error_seen = 0;
  reported_errors = decoder.errors;
  put32(body, now_us);
  put32(body + 4, (uint32_t)left);
  put32(body + 8, (uint32_t)right);
  put16(body + 12, (uint16_t)left_duty);
  put16(body + 14, (uint16_t)right_duty);
  body[16] = status;
  put16(body + 17, decoder.errors);
  body[19] = last_rx_seq;
  send(WMR_TELEMETRY, body, sizeof(body));
}

static void handle(const uint8_t *payload) {
  const uint8_t *body = payload + 3;
  last_rx_seq = payload[2];
  last_command_ms = millis();
  flags &= (uint8_t)~WMR_FLAG_WATCHDOG; /* any valid command feeds the watchdog */
  switch (payload[1]) {
    case WMR_SET_DUTY:
      apply((int16_t)get16(body), (int16_t)get16(body + 2));
      break;
    case WMR_SET_TELEMETRY: {
      uint16_t hz = get16(body);
      telemetry_hz = hz > WMR_TELEMETRY_HZ_MAX ? WMR_TELEMETRY_HZ_MAX : hz;
      break;
    }
    case WMR_SET_WATCHDOG: {
      uint16_t ms = get16(body);
      watchdog_ms = ms < 10 ? 10 : ms;
      break;
    }
    case WMR_ESTOP:
      if (body[0]) flags |= WMR_FLAG_ESTOP; else flags &= (uint8_t)~WMR_FLAG_ESTOP;
      apply(left_duty, right_duty);
      break;
    case WMR_PING:
      send(WMR_PONG, body, 4);
      break;
    case WMR_HELLO_REQUEST:
      send_hello();
      break;
    default:
      frame_error_seen = 1; /* a valid frame of a type only the host sends back */
      break;
  }
}

void setup() {
  wdt_disable();
  pinMode(PIN_LEFT_IN1, OUTPUT);
  pinMode(PIN_LEFT_IN2, OUTPUT);
  pinMode(PIN_RIGHT_IN1, OUTPUT);
  pinMode(PIN_RIGHT_IN2, OUTPUT);
  pinMode(PIN_LEFT_PWM, OUTPUT);
  pinMode(PIN_RIGHT_PWM, OUTPUT);
#ifdef PIN_STANDBY
  pinMode(PIN_STANDBY, OUTPUT);
  digitalWrite(PIN_STANDBY, HIGH);
#endif
  apply(0, 0);
  pinMode(PIN_LEFT_ENC_A, INPUT_PULLUP);
  pinMode(PIN_LEFT_ENC_B, INPUT_PULLUP);
  pinMode(PIN_RIGHT_ENC_A, INPUT_PULLUP);
  pinMode(PIN_RIGHT_ENC_B, INPUT_PULLUP);
  attachInterrupt(digitalPinToInterrupt(PIN_LEFT_ENC_A), left_encoder_isr, CHANGE);
  attachInterrupt(digitalPinToInterrupt(PIN_RIGHT_ENC_A), right_encoder_isr, CHANGE);
  wmr_decoder_init(&decoder);
  Serial.begin(WMR_BAUD);
  send_hello();
  next_telemetry_us = micros();
  wdt_enable(WDTO_250MS); /* a loop that hangs for 250 ms resets the board: motors off */
}

void loop() {
  wdt_reset();
  uint8_t payload[WMR_MAX_PAYLOAD];
  while (Serial.available() > 0) {
    if (wmr_decoder_feed(&decoder, (uint8_t)Serial.read(), payload) > 0) handle(payload);
  }
  if (!(flags & WMR_FLAG_WATCHDOG) && millis() - last_command_ms > watchdog_ms) {
    flags |= WMR_FLAG_WATCHDOG;
    apply(0, 0);
  }
  uint32_t now_us = micros();
  if (telemetry_hz && (int32_t)(now_us - next_telemetry_us) >= 0) {
    next_telemetry_us += 1000000UL / telemetry_hz;
    if ((int32_t)(now_us - next_telemetry_us) > 0) next_telemetry_us = now_us; /* fell behind */
    send_telemetry(now_us);
  }
}
