/* wmr_firmware: the Arduino Uno side of wmr_control (docs/PROTOCOL.md).
 *
 * Applies the signed PWM duty the host sends to two DC motors (20 kHz on Timer1), counts two
 * quadrature encoders by interrupts, and sends telemetry (counts, microseconds, applied duty,
 * status) at a set rate.
 *
 * Safety, all of it in a 1 kHz tick (Timer2) that the main loop cannot delay:
 * - Only SET_DUTY feeds the watchdog. The motors are at zero no later than watchdog_ms after
 *   the last one, whatever else arrives (pings, telemetry echoes, garbage).
 * - An e-stop holds the motors off until released; a reversal passes through zero with a
 *   dead time; duty changes are slew-limited.
 * - The AVR's hardware watchdog (250 ms) resets a hung loop. Every boot increments a counter
 *   in EEPROM (spread over 64 cells, see count_this_boot) and reports it, with the reset cause, in HELLO; telemetry says UNCONFIGURED
 *   until the host has set the watchdog, so a host sees a reset at the first frame.
 * - Input is decoded at most WMR_RX_BYTES_PER_PASS bytes per loop pass and replies are
 *   rate-limited and never block, so a flood cannot starve the loop or the telemetry.
 */
#include <Arduino.h>
#include <avr/eeprom.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "config.h"
#include "protocol.h"

/* MCUSR must be read and cleared before the watchdog can be disabled (WDRF overrides WDE),
 * and before .bss is zeroed: so in .init3, into a .noinit variable. Optiboot clears MCUSR
 * itself and passes its value in r2; that is the fallback when MCUSR reads 0. */
static uint8_t reset_cause __attribute__((section(".noinit")));
void early_init(void) __attribute__((naked, used, section(".init3")));
void early_init(void) {
  uint8_t r2_value;
  __asm__ __volatile__("mov %0, r2" : "=r"(r2_value));
  reset_cause = MCUSR ? MCUSR : (r2_value & 0x0F);
  MCUSR = 0;
  wdt_disable();
  /* Paint the free RAM above .bss, so that the peak stack can be measured (see
   * docs/BENCHMARKS.md). Nothing is on the stack yet: this code is inlined into the
   * start-up sequence, not called. */
  extern uint8_t _end;
  for (uint8_t *p = &_end; p < (uint8_t *)RAMEND; ++p) *p = 0xC5;
}

/* Encoders: counted in the interrupts, read atomically by the loop. */
static volatile int32_t left_count = 0, right_count = 0;
static volatile uint8_t last_pinc = 0;

/* Motor channels: the loop sets the target, the tick moves the output toward it. */
/* In signed PWM counts of WMR_PWM_TOP + 1: the loop converts the host's 1/10000 once, so the
 * tick does no division and the pins change a few microseconds after it starts. */
typedef struct {
  int16_t target;   /* wanted duty */
  int16_t applied;  /* duty at the pins now */
  uint8_t dead_ms;  /* ticks the stop state is still held before a reversal */
} channel_t;
#define WMR_PWM_STEPS (WMR_PWM_TOP + 1)
#define WMR_SLEW_COUNTS_PER_MS ((int16_t)((long)WMR_SLEW_PER_MS * WMR_PWM_STEPS / 10000L))
static volatile channel_t left_motor, right_motor;
static volatile uint16_t watchdog_ticks_left = 0;  /* 0: tripped (motors off) */
/* Telemetry reports the mean duty at the pins over the interval the frame closes, which is
 * what the motors got (a command lands mid-interval, the slew spreads it). The tick sums the
 * PWM counts of the millisecond that just ended, before it changes the outputs; the part of
 * the present millisecond is read from Timer2's counter when a frame is made (a frame that
 * closed mid-millisecond has reported that part already: carried). A sum taken after the
 * change would credit each millisecond's duty to the one before it: a 1 ms lead that an
 * identification reads as extra inertia (m/G 0.2 to 0.9 % high, measured). */
static volatile int32_t left_pwm_sum = 0, right_pwm_sum = 0;  /* PWM counts x ticks */
static volatile uint32_t duty_ticks = 0;
static int32_t left_carried = 0, right_carried = 0;           /* PWM counts x timer counts */
static uint16_t carried_timer_counts = 0;
static volatile uint8_t flags = WMR_FLAG_WATCHDOG | WMR_FLAG_UNCONFIGURED;
static volatile uint16_t reply_tokens = WMR_REPLY_BURST;
static volatile uint8_t reply_refill_ms = WMR_REPLY_PERIOD_MS;
static volatile uint8_t stop_mode = WMR_STOP_MODE_DEFAULT;

static wmr_decoder decoder;
static uint16_t telemetry_hz = WMR_TELEMETRY_HZ_DEFAULT;
static uint16_t watchdog_ms = WMR_WATCHDOG_MS_DEFAULT;
static uint32_t next_telemetry_us = 0;
static uint32_t boot_count = 0;
static uint8_t frame_error_seen = 0, reply_dropped = 0;
static uint32_t reported_errors = 0;
static uint8_t telemetry_seq = 0, reply_seq = 0, last_duty_seq = 0;
static uint16_t battery_mv = 0;          /* 0: not measured */

#if WMR_BATTERY
/* One conversion per telemetry frame, started after the frame and read before the next:
 * never waited for (a conversion takes 104 us at clk/128). A light low-pass (3/4 old). */
static void battery_update() {
  if (ADCSRA & _BV(ADSC)) return;
  /* Divided first: ADC x 5000 x 3000 would overflow 32 bits. */
  uint32_t mv = (uint32_t)ADC * 5000UL / 1024UL * WMR_BATTERY_DIVIDER_X1000 / 1000UL;
  battery_mv = battery_mv ? (uint16_t)((3UL * battery_mv + mv) / 4UL) : (uint16_t)mv;
  ADCSRA |= _BV(ADSC);
}
#endif

/* ---- Encoders: direct port reads (an edge costs a few dozen cycles, not 16 us). ----
 * Forward is the Gray sequence (A, B) = 00, 10, 11, 01: after an A edge A != B counts up,
 * after a B edge A == B counts up. */
ISR(INT0_vect) {
  uint8_t a = PIND & _BV(PD2), b = PINC & _BV(PC0);
  if ((a != 0) != (b != 0)) left_count++; else left_count--;
}
ISR(INT1_vect) {
  uint8_t a = PIND & _BV(PD3), b = PINC & _BV(PC1);
  if ((a != 0) != (b != 0)) right_count++; else right_count--;
}
#if WMR_ENCODER == WMR_ENCODER_X4
ISR(PCINT1_vect) {
  uint8_t c = PINC, d = PIND;
  uint8_t changed = c ^ last_pinc;
  last_pinc = c;
  if (changed & _BV(PC0)) {
    if (((d & _BV(PD2)) != 0) == ((c & _BV(PC0)) != 0)) left_count++; else left_count--;
  }
  if (changed & _BV(PC1)) {
    if (((d & _BV(PD3)) != 0) == ((c & _BV(PC1)) != 0)) right_count++; else right_count--;
  }
}
#endif

/* ---- Motor outputs, written to the ports directly (the tick runs in an interrupt). ---- */
static void set_pwm(uint8_t right, uint16_t counts) {
  /* counts 0: the pin is disconnected from the timer and held low (fast PWM would still
   * give a one-cycle pulse at OCR = 0); else OCR = counts - 1 gives counts / 800. */
  uint8_t com = right ? _BV(COM1B1) : _BV(COM1A1);
  uint8_t pin = right ? _BV(PB2) : _BV(PB1);
  if (counts == 0) {
    TCCR1A &= (uint8_t)~com;
    PORTB &= (uint8_t)~pin;
    /* And a zero compare (buffered: in place by the next period), so that reconnecting the
     * pin later never starts with the old compare for the rest of a period. */
    if (right) OCR1B = 0; else OCR1A = 0;
    return;
  }
  if (right) OCR1B = counts - 1; else OCR1A = counts - 1;
  TCCR1A |= com;
}

static void set_direction(uint8_t right, uint8_t in1, uint8_t in2) {
  if (right) {
    if (in1) PORTB |= _BV(PB4); else PORTB &= (uint8_t)~_BV(PB4);
    if (in2) PORTB |= _BV(PB3); else PORTB &= (uint8_t)~_BV(PB3);
  } else {
    if (in1) PORTD |= _BV(PD7); else PORTD &= (uint8_t)~_BV(PD7);
    if (in2) PORTB |= _BV(PB0); else PORTB &= (uint8_t)~_BV(PB0);
  }
}

#if WMR_DRIVER == WMR_DRIVER_L298N
/* The L298N brakes with its enable at full and both inputs low. Leaving the brake, the
 * enable's compare is double-buffered (the new one takes effect at the end of the PWM
 * period, up to 50 us on): inputs set at once would drive the motor at full duty until
 * then. So the compare is set first, the inputs still low (braking at the new duty), and
 * the inputs at the next tick, long after the compare took effect. */
static volatile uint8_t braking[2] = {0, 0};
static volatile uint8_t leaving_brake[2] = {0, 0};

static void finish_leaving_brake(volatile channel_t *channel, uint8_t right) {
  if (!leaving_brake[right]) return;
  leaving_brake[right] = 0;
  if (channel->applied != 0) set_direction(right, channel->applied > 0, channel->applied < 0);
}
#endif

static void write_output(uint8_t right, int16_t duty) {
  uint16_t counts = (uint16_t)(duty < 0 ? -duty : duty);
  if (counts == 0) {
#if WMR_DRIVER == WMR_DRIVER_TB6612
    set_pwm(right, 0);
    set_direction(right, stop_mode, stop_mode);   /* IN1 = IN2 = H brakes, L coasts */
#elif WMR_DRIVER == WMR_DRIVER_L298N
    set_direction(right, 0, 0);                   /* enable H brakes, enable L coasts */
    if (stop_mode) set_pwm(right, WMR_PWM_TOP + 1); else set_pwm(right, 0);
    braking[right] = stop_mode;
    leaving_brake[right] = 0;
#else
    set_pwm(right, 0);                            /* PWM low: the board brakes */
#endif
    return;
  }
#if WMR_DRIVER == WMR_DRIVER_PWM_DIR
  set_direction(right, duty > 0, 0);              /* DIR high: forward */
#elif WMR_DRIVER == WMR_DRIVER_L298N
  if (braking[right]) {
    braking[right] = 0;
    leaving_brake[right] = 1;
    set_pwm(right, counts);                       /* the inputs follow at the next tick */
    return;
  }
  set_direction(right, duty > 0, duty < 0);
#else
  set_direction(right, duty > 0, duty < 0);
#endif
  set_pwm(right, counts);
}

/* One millisecond of a channel: toward the target by at most the slew, through zero, and
 * a reversal holds the stop state for the dead time first. */
static void channel_tick(volatile channel_t *channel, uint8_t right) {
  if (channel->dead_ms) {
    channel->dead_ms--;
    return;
  }
  int16_t applied = channel->applied, target = channel->target;
  int16_t goal = ((applied > 0 && target < 0) || (applied < 0 && target > 0)) ? 0 : target;
  int16_t next;
  const int16_t slew = WMR_SLEW_COUNTS_PER_MS;
  if (goal > applied) next = (goal - applied > slew) ? applied + slew : goal;
  else next = (applied - goal > slew) ? applied - slew : goal;
  if (next == applied) return;
  if (next == 0 && goal != target) channel->dead_ms = WMR_DEAD_TIME_MS;
  channel->applied = next;
  write_output(right, next);
}

/* Zero at once, skipping the slew (watchdog, e-stop); a reversal after it waits the dead
 * time too. Called with interrupts off or from the tick. */
static void channel_stop(volatile channel_t *channel, uint8_t right) {
  channel->target = 0;
  if (channel->applied != 0) channel->dead_ms = WMR_DEAD_TIME_MS;
  channel->applied = 0;
  write_output(right, 0);
}

/* Timer2 compare match, 1 kHz: the software watchdog, the motor outputs, the reply bucket. */
ISR(TIMER2_COMPA_vect) {
  left_pwm_sum += left_motor.applied;  /* the millisecond that ended, before any change */
  right_pwm_sum += right_motor.applied;
  duty_ticks++;
  if (watchdog_ticks_left && --watchdog_ticks_left == 0) {
    flags |= WMR_FLAG_WATCHDOG;
    channel_stop(&left_motor, 0);
    channel_stop(&right_motor, 1);
  }
#if WMR_DRIVER == WMR_DRIVER_L298N
  finish_leaving_brake(&left_motor, 0);
  finish_leaving_brake(&right_motor, 1);
#endif
  channel_tick(&left_motor, 0);
  channel_tick(&right_motor, 1);
  if (--reply_refill_ms == 0) {
    reply_refill_ms = WMR_REPLY_PERIOD_MS;
    if (reply_tokens < WMR_REPLY_BURST) reply_tokens++;
  }
}

/* ---- Frames out: never blocking. ---- */
static void put16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static void put32(uint8_t *p, uint32_t v) { put16(p, (uint16_t)v); put16(p + 2, (uint16_t)(v >> 16)); }
static uint16_t get16(const uint8_t *p) { return (uint16_t)p[0] | ((uint16_t)p[1] << 8); }

/* Queue a frame if the UART's buffer has room for all of it; else drop it, return 0. */
static uint8_t send(uint8_t type, uint8_t seq, const uint8_t *body, uint8_t length) {
  uint8_t payload[WMR_MAX_PAYLOAD];
  uint8_t frame[WMR_MAX_FRAME];
  payload[0] = WMR_PROTOCOL_VERSION;
  payload[1] = type;
  payload[2] = seq;
  payload[3] = length;
  memcpy(payload + WMR_HEADER, body, length);
  size_t n = wmr_frame_encode(payload, (size_t)length + WMR_HEADER, frame);
  if ((size_t)Serial.availableForWrite() < n) return 0;
  Serial.write(frame, n);
  return 1;
}

/* A reply (PONG, HELLO, NACK) goes out only if the rate limit and the UART allow. */
static void reply(uint8_t type, const uint8_t *body, uint8_t length) {
  uint8_t allowed = 0;
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
    if (reply_tokens) {
      reply_tokens--;
      allowed = 1;
    }
  }
  if (allowed && send(type, reply_seq, body, length)) reply_seq++;
  else reply_dropped = 1;
}

static void send_hello() {
  uint8_t body[15];
  body[0] = WMR_PROTOCOL_VERSION;
  body[1] = WMR_DRIVER;
  body[2] = reset_cause;
  body[3] = stop_mode;
  body[4] = WMR_ENCODER;
  put16(body + 5, telemetry_hz);
  put16(body + 7, watchdog_ms);
  put32(body + 9, boot_count);
  put16(body + 13, WMR_PWM_HZ / 10);
  reply(WMR_HELLO, body, sizeof(body));
}

static void nack(const uint8_t *payload, uint8_t reason) {
  uint8_t body[3] = {payload[1], payload[2], reason};
  reply(WMR_NACK, body, sizeof(body));
}

/* Returns 0 if the UART had no room: the loop tries again on its next pass. */
static uint8_t send_telemetry() {
  uint8_t body[24];
  uint32_t now_us;
  int32_t left, right, left_sum, right_sum;
  int16_t left_pwm, right_pwm;
  uint32_t ticks;
  uint16_t timer_counts;
  uint8_t status;
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {   /* one instant: the clock, the counts, the sums */
    now_us = micros();
    left = left_count;
    right = right_count;
    left_pwm = left_motor.applied;
    right_pwm = right_motor.applied;
    left_sum = left_pwm_sum;
    right_sum = right_pwm_sum;
    ticks = duty_ticks;
    /* Timer counts since the last tick the sums hold: past OCR2A if a tick is pending (the
     * counter wrapped, the interrupt waits for this block; read again after the flag). */
    timer_counts = TCNT2;
    if (TIFR2 & _BV(OCF2A)) timer_counts = (uint16_t)TCNT2 + OCR2A + 1;
    status = flags;
  }
  const uint16_t per_tick = OCR2A + 1;
  float elapsed = (float)ticks * per_tick + timer_counts - carried_timer_counts;
  int32_t left_part = (int32_t)left_pwm * timer_counts;
  int32_t right_part = (int32_t)right_pwm * timer_counts;
  const float scale = 10000.0f / WMR_PWM_STEPS;       /* PWM counts to 1/10000 */
  float left_mean = left_pwm, right_mean = right_pwm;  /* the present duty if no time passed */
  if (elapsed > 0) {
    left_mean = ((float)left_sum * per_tick + left_part - left_carried) / elapsed;
    right_mean = ((float)right_sum * per_tick + right_part - right_carried) / elapsed;
  }
  int16_t left_duty = (int16_t)lroundf(scale * left_mean);
  int16_t right_duty = (int16_t)lroundf(scale * right_mean);
  if (frame_error_seen || decoder.errors != reported_errors) status |= WMR_FLAG_FRAME_ERROR;
  if (reply_dropped) status |= WMR_FLAG_REPLY_DROPPED;
  put32(body, now_us);
  put32(body + 4, (uint32_t)left);
  put32(body + 8, (uint32_t)right);
  put16(body + 12, (uint16_t)left_duty);
  put16(body + 14, (uint16_t)right_duty);
  body[16] = status;
  put32(body + 17, decoder.errors);
  body[21] = last_duty_seq;
#if WMR_BATTERY
  battery_update();
#endif
  put16(body + 22, battery_mv);
  if (!send(WMR_TELEMETRY, telemetry_seq, body, sizeof(body))) return 0;
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {   /* what was reported is taken out of the sums */
    left_pwm_sum -= left_sum;
    right_pwm_sum -= right_sum;
    duty_ticks -= ticks;
  }
  left_carried = left_part;
  right_carried = right_part;
  carried_timer_counts = timer_counts;
  telemetry_seq++;
  frame_error_seen = reply_dropped = 0;
  reported_errors = decoder.errors;
  return 1;
}

/* With telemetry off no frame takes the sums out: close their interval without one, so they
 * stay bounded (at full duty they overflow int32 after 45 min) and the first frame after
 * telemetry comes back reports its own interval, not the time it was off. */
static void discard_duty_sums() {
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {   /* as send_telemetry closes an interval */
    uint16_t timer_counts = TCNT2;
    if (TIFR2 & _BV(OCF2A)) timer_counts = (uint16_t)TCNT2 + OCR2A + 1;
    left_pwm_sum = right_pwm_sum = 0;
    duty_ticks = 0;
    left_carried = (int32_t)left_motor.applied * timer_counts;
    right_carried = (int32_t)right_motor.applied * timer_counts;
    carried_timer_counts = timer_counts;
  }
}

/* ---- Frames in. ---- */
/* 1/10000 to PWM counts, rounded half away from zero (|duty| <= 10000: handle checks). */
static int16_t to_pwm_counts(int16_t duty) {
  int32_t magnitude = duty < 0 ? -(int32_t)duty : duty;
  int16_t counts = (int16_t)((magnitude * WMR_PWM_STEPS + 5000L) / 10000L);
  return duty < 0 ? -counts : counts;
}

static void set_duty(int16_t left, int16_t right) {
  left = to_pwm_counts(left);
  right = to_pwm_counts(right);
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
    if (flags & WMR_FLAG_ESTOP) {
      left_motor.target = right_motor.target = 0;
    } else {
      left_motor.target = left;
      right_motor.target = right;
      flags &= (uint8_t)~WMR_FLAG_WATCHDOG;
    }
    /* The tick stops the motors when this reaches 0. Loaded two short, the stop lands
     * (watchdog_ms - 3, watchdog_ms - 2] ms after this frame is handled: the two spare
     * milliseconds cover the frame's way through the UART and the loop, so the motors are
     * at zero no later than watchdog_ms after the frame's last byte. (One was not always
     * enough: under a stream of commands and telemetry the loop once handled a frame 1.01 ms
     * after its last byte, and the stop came 200.014 ms after it.) */
    watchdog_ticks_left = watchdog_ms - 2;
  }
}

static void handle(const uint8_t *payload) {
  const uint8_t *body = payload + WMR_HEADER;
  switch (payload[1]) {
    case WMR_SET_DUTY: {
      int16_t left = (int16_t)get16(body), right = (int16_t)get16(body + 2);
      /* Beyond full scale is refused, never clamped to full power: the motors keep what
       * they had, and the watchdog is not fed by it. */
      if (left > 10000 || left < -10000 || right > 10000 || right < -10000) {
        nack(payload, WMR_NACK_OUT_OF_RANGE);
        break;
      }
      last_duty_seq = payload[2];
      set_duty(left, right);
      break;
    }
    case WMR_SET_TELEMETRY: {
      uint16_t hz = get16(body);
      if (hz > WMR_TELEMETRY_HZ_MAX) nack(payload, WMR_NACK_OUT_OF_RANGE);
      else telemetry_hz = hz;
      break;
    }
    case WMR_SET_WATCHDOG: {
      uint16_t ms = get16(body);
      if (ms < WMR_WATCHDOG_MS_MIN || ms > WMR_WATCHDOG_MS_MAX) {
        nack(payload, WMR_NACK_OUT_OF_RANGE);
      } else {
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
          watchdog_ms = ms;
          if (watchdog_ticks_left > ms - 2) watchdog_ticks_left = ms - 2;
          flags &= (uint8_t)~WMR_FLAG_UNCONFIGURED;
        }
      }
      break;
    }
    case WMR_ESTOP:
      if (body[0] > 1) {
        nack(payload, WMR_NACK_OUT_OF_RANGE);
      } else {
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
          if (body[0]) {
            flags |= WMR_FLAG_ESTOP;
            channel_stop(&left_motor, 0);
            channel_stop(&right_motor, 1);
          } else {
            flags &= (uint8_t)~WMR_FLAG_ESTOP;  /* stays still until the next SET_DUTY */
          }
        }
      }
      break;
    case WMR_SET_STOP_MODE:
      if (body[0] > 1) nack(payload, WMR_NACK_OUT_OF_RANGE);
#if WMR_DRIVER == WMR_DRIVER_PWM_DIR
      else if (body[0] == 0) nack(payload, WMR_NACK_UNSUPPORTED);   /* it cannot coast */
#endif
      else stop_mode = body[0];
      break;
    case WMR_PING: {
      /* The token, and the firmware's clock now: the host maps this clock to its own from
       * the round trips. */
      uint8_t pong[8];
      memcpy(pong, body, 4);
      put32(pong + 4, micros());
      reply(WMR_PONG, pong, sizeof(pong));
      break;
    }
    case WMR_HELLO_REQUEST:
      send_hello();
      break;
    default:
      frame_error_seen = 1; /* a valid frame of a type only the robot sends */
      break;
  }
}

/* The boot count lives in a ring of WMR_BOOT_SLOTS 4-byte slots at the start of the EEPROM,
 * the newest the largest count: each boot writes the slot after the newest, so a cell is
 * written once every WMR_BOOT_SLOTS boots (the datasheet's 100,000 writes per cell last
 * 6.4 million boots, against 100,000 with one slot). An erased slot reads 0xFFFFFFFF; an
 * EEPROM of the one-slot firmware (slot 0 only) counts on from its value. */
#define WMR_BOOT_SLOTS 64
static uint32_t count_this_boot(void) {
  uint32_t newest = 0;
  uint8_t newest_slot = WMR_BOOT_SLOTS - 1;      /* all erased: the first boot goes to 0 */
  for (uint8_t slot = 0; slot < WMR_BOOT_SLOTS; ++slot) {
    uint32_t count = eeprom_read_dword((const uint32_t *)(slot * 4));
    if (count != 0xFFFFFFFFUL && count >= newest) {
      newest = count;
      newest_slot = slot;
    }
  }
  uint8_t next = (uint8_t)((newest_slot + 1) % WMR_BOOT_SLOTS);
  eeprom_update_dword((uint32_t *)(next * 4), newest + 1);
  return newest + 1;
}

void setup() {
  /* Outputs first, all off: direction pins, PWM pins, the TB6612's standby. */
  DDRB |= _BV(PB0) | _BV(PB1) | _BV(PB2) | _BV(PB3) | _BV(PB4);
  DDRD |= _BV(PD7) | _BV(PD4);
  PORTD |= _BV(PD4);                                   /* STBY high: TB6612 enabled */
  /* Timer1: fast PWM, TOP = ICR1 (mode 14), no prescaler: 20 kHz. */
  TCCR1A = _BV(WGM11);
  TCCR1B = _BV(WGM13) | _BV(WGM12) | _BV(CS10);
  ICR1 = WMR_PWM_TOP;
  write_output(0, 0);
  write_output(1, 0);
  /* Encoders: pull-ups, any change on INT0/INT1 (and on PC0/PC1 for x4). */
  DDRD &= (uint8_t)~(_BV(PD2) | _BV(PD3));
  DDRC &= (uint8_t)~(_BV(PC0) | _BV(PC1));
  PORTD |= _BV(PD2) | _BV(PD3);
  PORTC |= _BV(PC0) | _BV(PC1);
  /* Setting the sense mode can raise a flag (datasheet 13.2.1): cleared before enabling,
   * or the first interrupt would count an edge that never happened. */
  EICRA = _BV(ISC00) | _BV(ISC10);
  EIFR = _BV(INTF0) | _BV(INTF1);
  EIMSK = _BV(INT0) | _BV(INT1);
#if WMR_ENCODER == WMR_ENCODER_X4
  last_pinc = PINC;
  PCMSK1 = _BV(PCINT8) | _BV(PCINT9);
  PCIFR = _BV(PCIF1);
  PCICR |= _BV(PCIE1);
#endif
  /* Timer2: CTC, clk/64, OCR2A = 249: a 1 kHz tick. */
  TCCR2A = _BV(WGM21);
  TCCR2B = _BV(CS22);
  OCR2A = 249;
  TIMSK2 = _BV(OCIE2A);

#if WMR_BATTERY
  ADMUX = _BV(REFS0) | WMR_BATTERY_CHANNEL;             /* AVCC reference */
  DIDR0 |= _BV(WMR_BATTERY_CHANNEL);
  ADCSRA = _BV(ADEN) | _BV(ADSC) | _BV(ADPS2) | _BV(ADPS1) | _BV(ADPS0);
#endif

  boot_count = count_this_boot();

  wmr_decoder_init(&decoder);
  Serial.begin(WMR_BAUD);
  send_hello();
  next_telemetry_us = micros();
  wdt_enable(WDTO_250MS); /* a loop that hangs for 250 ms resets the board: motors off */
}

void loop() {
  wdt_reset();
  /* GPIOR0 is 1 while a pass does work: the harness measures the loop's CPU share from it
   * (an idle pass, which only looks for work, counts as idle). */
  uint8_t payload[WMR_MAX_PAYLOAD];
  for (uint8_t n = 0; n < WMR_RX_BYTES_PER_PASS && Serial.available() > 0; ++n) {
    GPIOR0 = 1;
    if (wmr_decoder_feed(&decoder, (uint8_t)Serial.read(), payload) > 0) handle(payload);
  }
  uint32_t now_us = micros();
  if (!telemetry_hz) {
    discard_duty_sums();
  } else if ((int32_t)(now_us - next_telemetry_us) >= 0) {
    GPIOR0 = 1;
    if (send_telemetry()) {
      next_telemetry_us += 1000000UL / telemetry_hz;
      if ((int32_t)(now_us - next_telemetry_us) > 0) next_telemetry_us = now_us; /* behind */
    }
  }
  GPIOR0 = 0;
}
