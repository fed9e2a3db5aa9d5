/* wmr_harness: run the firmware in simavr with its UART on a pseudo-terminal and two
 * simulated DC motors with quadrature encoders, in real time.
 *
 *   wmr_harness FIRMWARE.elf LINK_PATH [--fast] [--driver pwm_dir|tb6612|l298n] [--robot FILE]
 *               [--eeprom FILE] [--pose-period-us N]
 *
 * The link path (a symlink to the pty's slave side) is an argument, so tests can run side by
 * side. What the harness sees is printed on stdout, one event a line, times in simulated
 * microseconds and in CLOCK_MONOTONIC nanoseconds (comparable with other processes):
 *   boot SIM_US WALL_NS                    the AVR started (power-on or reset)
 *   clock SIM_US                           Timer0 started: the firmware's micros() is the
 *                                          simulated time since then (to its 4 us step)
 *   rx SIM_US WALL_NS TAKEN_US HEX         a frame the host sent: SIM_US when its delimiter's
 *                                          stop bit ended on the wire, TAKEN_US when the
 *                                          firmware read that byte from UDR0 ("-" if it never
 *                                          did: receiver off, overrun, or a reset first)
 *   tx SIM_US HEX                          a frame the firmware sent, at its delimiter byte
 *   pwm SIM_US WALL_NS L R LMODE RMODE HZ  the motor outputs changed: signed duty per wheel,
 *                                          drive/brake/coast, PWM frequency
 *   pose SIM_US X Y THETA V W              the robot's true state (of P), every 10 ms (or
 *                                          --pose-period-us, a multiple of the 50 us step)
 * The battery's terminal voltage (the plant's, sagging with the motors' current) goes to A2
 * through a 3:1 divider, as config.h's default.
 *   lag SIM_US WALL_NS PEAK_US             simulated time fell behind the wall clock by more
 *                                          than 2 ms from SIM_US on, PEAK_US at most (printed
 *                                          when it has caught up)
 *   stats SIM_US key=value ...             on SIGUSR2 and at exit: cycles, loop busy cycles,
 *                                          per-vector interrupt counts and cycles, peak stack,
 *                                          each wheel's quadrature phase (x4 counts), the
 *                                          largest lag behind the wall clock (max_lag_us)
 * SIGUSR1 resets the AVR (an external reset, as DTR or the reset button does).
 *
 * The robot: the project's plant (sim/plant.c, held to wmr_sim/plant.py by a test): rigid
 * body, DC motors, driver dead band and current limit, friction, with the parameters of
 * --robot FILE ("name value" lines with the ROS names, robot.mass, motor.resistance, ...;
 * "start X Y THETA"; "encoder.counts_per_rev N", quadrature states per wheel turn, 3200 by
 * default; "encoder.noise STD" [rad] and "encoder.seed N", a Gaussian error on the wheel
 * angles before they are quantised; "truth.right_wheel_radius R", "truth.left_wheel_radius R"
 * and "truth.half_track L" [m], the true wheels the robot moves on where they are not the
 * nominal robot.* ones the host's odometry counts with; "fault KIND WHEEL FROM_S", a wiring
 * fault as wmr_sim.plant.WiringFault's from simulated second FROM_S on: motor_reversed,
 * encoder_reversed, encoder_dead, counts_doubled of WHEEL (left or right), motors_swapped,
 * encoders_swapped) over the project's defaults. The duty is read from Timer1's registers (simavr
 * 1.6 does not drive the pins for every PWM mode, and the registers are exact anyway) and
 * the driver's direction pins, held over each 50 us step; a coasting channel carries no
 * current. Quadrature phases of the wheel angles go to the encoder pins, at most one phase
 * change per wheel per step. The host's bytes go onto the wire one frame time apart (start,
 * data, parity and stop bits at the firmware's UBRR and UCSR0C: 10 bit times for 8N1), as
 * long as the host has written them: see "The wire" below.
 * SIGINT/SIGTERM remove the link and exit.
 */
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <pty.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/resource.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "avr_adc.h"
#include "avr_eeprom.h"
#include "avr_extint.h"
#include "avr_ioport.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_interrupts.h"
#include "sim_io.h"
#include "sim_time.h"

#include "plant.h"

/* ATmega328P data-space addresses (datasheet, register summary). */
#define REG_PORTB 0x25
#define REG_PORTD 0x2B
#define REG_GPIOR0 0x3E
#define REG_MCUSR 0x54
#define REG_TCCR1A 0x80
#define REG_TCCR1B 0x81
#define REG_TCCR0B 0x45
#define REG_ICR1L 0x86
#define REG_OCR1AL 0x88
#define REG_OCR1BL 0x8A
#define REG_UBRR0L 0xC4
#define REG_UBRR0H 0xC5
#define REG_UCSR0A 0xC0
#define REG_UCSR0C 0xC2
#define MCUSR_PORF 0x01
#define MCUSR_EXTRF 0x02
#define RAMEND 0x8FF
#define STACK_PAINT 0xC5

#define STEP_US 50
static long pose_every_steps = 200;  /* 10 ms; --pose-period-us */
#define NVECTORS 26

enum driver_kind { DRIVER_PWM_DIR, DRIVER_TB6612, DRIVER_L298N };
enum mode { MODE_DRIVE, MODE_BRAKE, MODE_COAST };
static const char *MODE_NAMES[] = {"drive", "brake", "coast"};

typedef struct {
  double angle;          /* rad */
  long phase;            /* quadrature phase fed to the firmware so far (signed) */
  avr_irq_t *irq_a, *irq_b;
  uint8_t bit_a, bit_b;  /* A on port D, B on port C */
} wheel_t;

typedef struct {
  double duty;
  int mode;
} output_t;

static avr_t *avr;
static int master_fd = -1;
static const char *link_path;
static volatile sig_atomic_t stopping = 0, reset_requested = 0, stats_requested = 0;
static int uart_ready = 1;
static wheel_t left, right;
static int fast = 0;
static int driver = DRIVER_PWM_DIR;
static plant_t plant;
static double phases_per_rev = 3200.0;   /* quadrature states per wheel turn: 64 CPR x 50 */
static double encoder_noise_rad = 0.0;   /* std of a Gaussian error on each wheel angle */
static uint64_t noise_state = 20261213;  /* the noise's seed ("encoder.seed" in --robot) */

/* A wiring fault ("fault KIND WHEEL FROM_S" in --robot), as wmr_sim.plant.WiringFault. */
enum fault_kind { FAULT_NONE, FAULT_MOTOR_REVERSED, FAULT_ENCODER_REVERSED, FAULT_ENCODER_DEAD,
                  FAULT_COUNTS_DOUBLED, FAULT_MOTORS_SWAPPED, FAULT_ENCODERS_SWAPPED };
static const char *FAULT_NAMES[] = {"none", "motor_reversed", "encoder_reversed", "encoder_dead",
                                    "counts_doubled", "motors_swapped", "encoders_swapped"};
#define FAULT_KINDS (sizeof(FAULT_NAMES) / sizeof(FAULT_NAMES[0]))
static int fault_kind = FAULT_NONE, fault_on_left = 1, fault_pivoted = 0;
static double fault_from_us = 0.0, fault_pivot = 0.0;

/* A standard normal number (splitmix64, Box-Muller): the same sequence for the same seed. */
static double gaussian(void) {
  double u[2];
  for (int i = 0; i < 2; ++i) {
    uint64_t z = (noise_state += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    u[i] = ((z ^ (z >> 31)) >> 11) * (1.0 / 9007199254740992.0);
  }
  return sqrt(-2.0 * log(u[0] + 1e-300)) * cos(2.0 * M_PI * u[1]);
}
static long steps = 0;
static avr_irq_t *battery_adc;            /* A2, through config.h's default 3:1 divider */
static uint32_t last_battery_mv = UINT32_MAX;
#define BATTERY_DIVIDER 3.0
static output_t last_left = {0, -1}, last_right = {0, -1};
static double last_hz = -1;
static uint8_t rx_frame[256];
static size_t rx_length = 0;

/* The wire. A byte enters simavr's UART at its start bit and is in UDR0 at its stop bit
 * (simavr's receive pump raises RXC one byte time after the first byte, then every byte
 * time while its FIFO holds more). simavr 1.6 counts a parity bit in every frame (11 bit
 * times for 8N1), so its pump drained slower than the wire fills it: the FIFO filled, the
 * feed waited on XOFF (at most 10/11 of the line rate) and bytes sat in it for up to 64
 * byte times. The harness holds the pump to the true frame time. Each frame the host sent
 * is reported with both instants: its delimiter's stop bit on the wire, and the firmware's
 * read of it from UDR0 (found by watching the FIFO's read cursor). */
static avr_uart_t *uart;
typedef struct {
  double wire_us;
  long long wall_ns;
  unsigned long long index;  /* the delimiter's number among the bytes the UART accepted */
  size_t length;
  uint8_t bytes[sizeof(rx_frame)];
} pending_frame_t;
#define PENDING_FRAMES uart_fifo_fifo_size   /* at most one delimiter per FIFO byte */
static pending_frame_t pending[PENDING_FRAMES];
static unsigned pending_head = 0, pending_count = 0;
static unsigned long long accepted_bytes = 0, taken_bytes = 0;
static unsigned last_read_cursor = 0;
/* Profiling: interrupt cycles per vector, and the loop's busy cycles (GPIOR0 = 1). */
static unsigned long long vector_count[NVECTORS], vector_cycles[NVECTORS];
static avr_cycle_count_t vector_started[NVECTORS];
static avr_cycle_count_t busy_since = 0, busy_cycles = 0, profile_from = 0;

static void on_signal(int signum) {
  if (signum == SIGUSR1) reset_requested = 1;
  else if (signum == SIGUSR2) stats_requested = 1;
  else stopping = 1;
}

static double sim_us(void) { return avr->cycle / (avr->frequency / 1e6); }

static int fault_active(void) { return fault_kind != FAULT_NONE && sim_us() >= fault_from_us; }

/* What the encoders of a miswired robot see of the wheel angles (a fault's counts go on from
 * where they were at its onset). */
static void miswire_encoders(double *right_angle, double *left_angle) {
  if (fault_kind == FAULT_ENCODERS_SWAPPED) {
    double swapped = *left_angle;
    *left_angle = *right_angle;
    *right_angle = swapped;
    return;
  }
  if (fault_kind != FAULT_ENCODER_REVERSED && fault_kind != FAULT_ENCODER_DEAD &&
      fault_kind != FAULT_COUNTS_DOUBLED) return;
  double *angle = fault_on_left ? left_angle : right_angle;
  if (!fault_pivoted) {
    fault_pivot = *angle;
    fault_pivoted = 1;
  }
  double moved = *angle - fault_pivot;
  *angle = fault_pivot + (fault_kind == FAULT_ENCODER_REVERSED ? -moved
                          : fault_kind == FAULT_COUNTS_DOUBLED ? 2.0 * moved : 0.0);
}

static long long wall_ns(void) {
  struct timespec now;
  clock_gettime(CLOCK_MONOTONIC, &now);
  return (long long)now.tv_sec * 1000000000LL + now.tv_nsec;
}


static uint8_t tx_frame[256];
static size_t tx_length = 0;

static void uart_output(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq; (void)param;
  uint8_t byte = (uint8_t)value;
  if (byte != 0) {
    if (tx_length < sizeof(tx_frame)) tx_frame[tx_length++] = byte;
  } else if (tx_length) {
    printf("tx %.1f ", sim_us());
    for (size_t i = 0; i < tx_length; ++i) printf("%02x", tx_frame[i]);
    printf("\n");
    tx_length = 0;
  }
  if (write(master_fd, &byte, 1) < 0 && errno != EAGAIN) { /* nobody reading: drop it */ }
}
static void uart_xon(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq; (void)value; (void)param; uart_ready = 1;
}
static void uart_xoff(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq; (void)value; (void)param; uart_ready = 0;
}

static void vector_running(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  int vector = (int)(long)param;
  if (value) {
    vector_started[vector] = avr->cycle;
  } else if (vector_started[vector]) {
    vector_count[vector]++;
    vector_cycles[vector] += avr->cycle - vector_started[vector];
    vector_started[vector] = 0;
  }
}

/* Timer0's clock select going from off to on starts the firmware's micros() (simavr shares
 * the register between the timer and this watcher: a write reaches both). */
static uint8_t timer0_running = 0;   /* cleared at each boot: a reset stops Timer0 */
static void tccr0b_write(struct avr_t *a, avr_io_addr_t addr, uint8_t v, void *param) {
  (void)param; (void)addr;
  if ((v & 7) && !timer0_running) {
    printf("clock %.1f\n", a->cycle * 1e6 / a->frequency);
    fflush(stdout);
  }
  timer0_running = (v & 7) != 0;
}

static void gpior0_write(struct avr_t *a, avr_io_addr_t addr, uint8_t v, void *param) {
  (void)param;
  if (v && !a->data[addr]) busy_since = a->cycle;
  else if (!v && a->data[addr] && busy_since) busy_cycles += a->cycle - busy_since;
  a->data[addr] = v;
}

/* The order of the outputs' writes, for the tests: "ocr A|B SIM_US" when a compare register
 * is written (its low byte completes the 16-bit write; the timer makes it active at the end
 * of the period), "dir R SIM_US IN1 IN2" when the right motor's direction inputs change
 * (both on PORTB; simavr shares at most 4 written registers with its own modules, so the
 * left motor's, on PORTD and PORTB, is not watched: the firmware runs the same code). */
static uint8_t shadow_portb = 0;

static void portb_write(struct avr_t *a, avr_io_addr_t addr, uint8_t v, void *param) {
  (void)a; (void)addr; (void)param;
  if ((v ^ shadow_portb) & ((1 << 4) | (1 << 3)))
    printf("dir R %.3f %d %d\n", sim_us(), (v >> 4) & 1, (v >> 3) & 1);
  shadow_portb = v;
}

static void ocr_write(struct avr_t *a, avr_io_addr_t addr, uint8_t v, void *param) {
  (void)a; (void)addr; (void)v;
  printf("ocr %c %.3f\n", param ? 'B' : 'A', sim_us());
}

/* Timer1: the PWM frequency, and the duty of one compare channel (or the pin level when
 * the channel is disconnected from the timer). */
static double timer1_hz(void) {
  static const int prescale[8] = {0, 1, 8, 64, 256, 1024, 0, 0};
  uint8_t a = avr->data[REG_TCCR1A], b = avr->data[REG_TCCR1B];
  int wgm = (a & 3) | ((b >> 1) & 0x0C), n = prescale[b & 7];
  uint16_t icr = avr->data[REG_ICR1L] | (avr->data[REG_ICR1L + 1] << 8);
  if (!n) return 0.0;
  if (wgm == 14) return avr->frequency / (double)n / (icr + 1.0);
  if (wgm == 5) return avr->frequency / (double)n / 256.0;
  if (wgm == 1) return avr->frequency / (double)n / 510.0;
  return 0.0;
}

static double timer1_duty(int com_bit, int ocr_address, int port_bit) {
  uint8_t a = avr->data[REG_TCCR1A];
  if (!(a & (1 << com_bit))) return (avr->data[REG_PORTB] >> port_bit) & 1 ? 1.0 : 0.0;
  uint16_t icr = avr->data[REG_ICR1L] | (avr->data[REG_ICR1L + 1] << 8);
  uint16_t ocr = avr->data[ocr_address] | (avr->data[ocr_address + 1] << 8);
  return ocr >= icr ? 1.0 : (ocr + 1.0) / (icr + 1.0);
}

static output_t output(double magnitude, int in1, int in2) {
  output_t out = {0.0, MODE_BRAKE};
  if (driver == DRIVER_PWM_DIR) {
    if (magnitude > 0) out = (output_t){in1 ? magnitude : -magnitude, MODE_DRIVE};
  } else if (in1 != in2) {
    if (magnitude > 0) out = (output_t){in1 ? magnitude : -magnitude, MODE_DRIVE};
    else out.mode = driver == DRIVER_TB6612 ? MODE_BRAKE : MODE_COAST;
  } else if (driver == DRIVER_TB6612) {
    out.mode = in1 ? MODE_BRAKE : MODE_COAST;       /* IN1 = IN2 = H: short brake */
  } else {
    out.mode = magnitude > 0 ? MODE_BRAKE : MODE_COAST;  /* L298N: enable H brakes */
  }
  return out;
}

/* The encoder outputs drive their pins harder than the AVR's pull-ups. simavr re-applies the
 * pull-ups to every input pin on each write to its PORT register (the firmware writes PORTD
 * for the direction pins) unless the pin is declared externally driven: so the levels are
 * declared, as well as raised. */
static void declare_encoder_levels(void) {
  static const int A[4] = {0, 1, 1, 0}, B[4] = {0, 0, 1, 1};
  uint8_t mask_a = left.bit_a | right.bit_a, mask_b = left.bit_b | right.bit_b;
  uint8_t value_a = (A[left.phase & 3] ? left.bit_a : 0) | (A[right.phase & 3] ? right.bit_a : 0);
  uint8_t value_b = (B[left.phase & 3] ? left.bit_b : 0) | (B[right.phase & 3] ? right.bit_b : 0);
  avr_ioport_external_t d = {.name = 'D', .mask = mask_a, .value = value_a};
  avr_ioport_external_t c = {.name = 'C', .mask = mask_b, .value = value_b};
  avr_ioctl(avr, AVR_IOCTL_IOPORT_SET_EXTERNAL('D'), &d);
  avr_ioctl(avr, AVR_IOCTL_IOPORT_SET_EXTERNAL('C'), &c);
}

/* Forward is the Gray sequence (A, B) = 00, 10, 11, 01. */
static void feed_encoder(wheel_t *wheel) {
  static const int A[4] = {0, 1, 1, 0}, B[4] = {0, 0, 1, 1};
  double angle = wheel->angle;
  if (encoder_noise_rad > 0.0) angle += encoder_noise_rad * gaussian();
  long target = (long)floor(angle / (2 * M_PI) * phases_per_rev);
  if (target == wheel->phase) return;
  long previous = wheel->phase & 3;
  wheel->phase += target > wheel->phase ? 1 : -1;
  long now = wheel->phase & 3;
  declare_encoder_levels();
  if (A[now] != A[previous]) avr_raise_irq(wheel->irq_a, A[now]);
  if (B[now] != B[previous]) avr_raise_irq(wheel->irq_b, B[now]);
}


static avr_cycle_count_t motors(struct avr_t *a, avr_cycle_count_t when, void *param) {
  (void)a; (void)param;
  uint8_t portd = avr->data[REG_PORTD], portb = avr->data[REG_PORTB];
  /* Left: PWM pin 9 = OC1A (COM1A1 = bit 7 of TCCR1A, PB1), IN1 = pin 7 (PD7), IN2 = 8 (PB0).
   * Right: PWM pin 10 = OC1B (COM1B1 = bit 5, PB2), IN1 = pin 12 (PB4), IN2 = pin 11 (PB3). */
  output_t out_left = output(timer1_duty(7, REG_OCR1AL, 1), (portd >> 7) & 1, portb & 1);
  output_t out_right = output(timer1_duty(5, REG_OCR1BL, 2), (portb >> 4) & 1,
                              (portb >> 3) & 1);
  double hz = timer1_hz();
  if (out_left.duty != last_left.duty || out_left.mode != last_left.mode ||
      out_right.duty != last_right.duty || out_right.mode != last_right.mode || hz != last_hz) {
    printf("pwm %.1f %lld %.5f %.5f %s %s %.1f\n", sim_us(), wall_ns(), out_left.duty,
           out_right.duty, MODE_NAMES[out_left.mode], MODE_NAMES[out_right.mode], hz);
    last_left = out_left;
    last_right = out_right;
    last_hz = hz;
  }
  double duty_right = out_right.duty, duty_left = out_left.duty;
  int coast_right = out_right.mode == MODE_COAST, coast_left = out_left.mode == MODE_COAST;
  int miswired = fault_active();
  if (miswired && fault_kind == FAULT_MOTOR_REVERSED) {
    if (fault_on_left) duty_left = -duty_left;
    else duty_right = -duty_right;
  } else if (miswired && fault_kind == FAULT_MOTORS_SWAPPED) {
    double duty = duty_left;
    int coast = coast_left;
    duty_left = duty_right, coast_left = coast_right;
    duty_right = duty, coast_right = coast;
  }
  plant_step(&plant, STEP_US * 1e-6, duty_right, duty_left, coast_right, coast_left);
  plant_wheel_angles(&plant, &right.angle, &left.angle);
  if (miswired) miswire_encoders(&right.angle, &left.angle);
  uint32_t battery_mv = (uint32_t)(plant.battery_V * 1000.0 / BATTERY_DIVIDER);
  if (battery_mv != last_battery_mv) {   /* only on a change: the raise is not free */
    avr_raise_irq(battery_adc, battery_mv);
    last_battery_mv = battery_mv;
  }
  feed_encoder(&left);
  feed_encoder(&right);
  if (++steps % pose_every_steps == 0) {
    printf("pose %.1f %.9f %.9f %.9f %.9f %.9f\n", sim_us(), plant.x[0], plant.x[1],
           plant.x[2], plant.x[3], plant.x[4]);
  }
  return when + avr_usec_to_cycles(avr, STEP_US);
}

/* The firmware paints the RAM above .bss at boot. The painted area starts at the first run
 * of 16 painted bytes; the lowest byte above it that is no longer painted is as deep as the
 * stack has ever reached (local arrays leave painted holes inside the stack, so the scan
 * goes up from the bottom, not down from the top). */
static int stack_peak_bytes(void) {
  int address = 0x100, run = 0;
  for (; address <= RAMEND && run < 16; ++address) {
    run = avr->data[address] == STACK_PAINT ? run + 1 : 0;
  }
  if (run < 16) return -1;
  while (address <= RAMEND && avr->data[address] == STACK_PAINT) ++address;
  return RAMEND + 1 - address;
}

/* Simulated time behind the wall clock. A board keeps real time on its own silicon; the
 * harness shares the host's CPU, so it runs at the highest CFS priority (nice -20, when
 * allowed) and tells the host each time it fell behind by more than LAG_REPORT_S:
 * "lag SIM_US WALL_NS PEAK_US" when the episode ends (SIM_US and WALL_NS at its start). */
#define LAG_REPORT_S 0.002
static double lag_peak_s = 0.0, lag_started_us = 0.0, max_lag_s = 0.0;
static long long lag_started_ns = 0;

static void note_lag(double behind_s) {
  if (behind_s > max_lag_s) max_lag_s = behind_s;
  if (behind_s > LAG_REPORT_S) {
    if (lag_peak_s == 0.0) {
      lag_started_us = sim_us();
      lag_started_ns = wall_ns();
    }
    if (behind_s > lag_peak_s) lag_peak_s = behind_s;
  } else if (lag_peak_s > 0.0 && behind_s < LAG_REPORT_S / 2) {
    printf("lag %.1f %lld %.1f\n", lag_started_us, lag_started_ns, lag_peak_s * 1e6);
    lag_peak_s = 0.0;
  }
}

static void print_stats(void) {
  printf("stats %.1f cycles=%llu loop_busy=%llu stack_peak=%d left_phase=%ld right_phase=%ld "
         "max_lag_us=%.1f", sim_us(), (unsigned long long)(avr->cycle - profile_from),
         (unsigned long long)busy_cycles, stack_peak_bytes(), left.phase, right.phase,
         max_lag_s * 1e6);
  for (int vector = 1; vector < NVECTORS; ++vector) {
    if (vector_count[vector]) {
      printf(" vector%d=%llu:%llu", vector, vector_count[vector], vector_cycles[vector]);
    }
  }
  printf("\n");
  fflush(stdout);
}

static void reset_profile(void) {
  memset(vector_count, 0, sizeof(vector_count));
  memset(vector_cycles, 0, sizeof(vector_cycles));
  busy_cycles = 0;
  profile_from = avr->cycle;
}

static void forget_the_uart(void);

static void boot(uint8_t cause) {
  timer0_running = 0;
  avr->data[REG_MCUSR] |= cause;
  forget_the_uart();
  printf("boot %.1f %lld\n", sim_us(), wall_ns());
  fflush(stdout);
}

static int open_link(void) {
  int slave_fd;
  char name[128];
  if (openpty(&master_fd, &slave_fd, name, NULL, NULL) < 0) {
    perror("openpty");
    return -1;
  }
  struct termios raw;
  tcgetattr(slave_fd, &raw);
  cfmakeraw(&raw);
  tcsetattr(slave_fd, TCSANOW, &raw);
  /* Keep the slave open ourselves: then bytes written before a host opens it are kept,
   * and a host that closes and reopens it finds the same pty. */
  fcntl(master_fd, F_SETFL, fcntl(master_fd, F_GETFL) | O_NONBLOCK);
  unlink(link_path);
  if (symlink(name, link_path) < 0) {
    perror(link_path);
    return -1;
  }
  fprintf(stderr, "wmr_harness: UART0 on %s -> %s\n", link_path, name);
  return 0;
}

/* The robot: the project's defaults, then what --robot FILE says. */
static int load_robot(const char *path) {
  plant_params_t params;
  plant_default_params(&params);
  double start[3] = {0, 0, 0};
  if (path) {
    FILE *file = fopen(path, "r");
    if (!file) {
      perror(path);
      return -1;
    }
    char name[64];
    double value;
    while (fscanf(file, "%63s", name) == 1) {
      int ok;
      if (strcmp(name, "start") == 0) {
        ok = fscanf(file, "%lf %lf %lf", &start[0], &start[1], &start[2]) == 3;
      } else if (strcmp(name, "fault") == 0) {
        char kind[32], wheel[16];
        double from_s;
        ok = fscanf(file, "%31s %15s %lf", kind, wheel, &from_s) == 3 && from_s >= 0 &&
             (strcmp(wheel, "left") == 0 || strcmp(wheel, "right") == 0);
        fault_kind = FAULT_NONE;
        for (size_t k = 1; ok && k < FAULT_KINDS; ++k) {
          if (strcmp(kind, FAULT_NAMES[k]) == 0) fault_kind = (int)k;
        }
        ok = ok && fault_kind != FAULT_NONE;
        fault_on_left = strcmp(wheel, "left") == 0;
        fault_from_us = from_s * 1e6;
      } else if (fscanf(file, "%lf", &value) != 1) {
        ok = 0;
      } else if (strcmp(name, "encoder.counts_per_rev") == 0) {
        phases_per_rev = value;
        ok = value > 0;
      } else if (strcmp(name, "encoder.noise") == 0) {
        encoder_noise_rad = value;
        ok = value >= 0;
      } else if (strcmp(name, "encoder.seed") == 0) {
        noise_state = (uint64_t)value;
        ok = value >= 0;
      } else {
        ok = plant_set_param(&params, name, value);
      }
      if (!ok) {
        fprintf(stderr, "wmr_harness: %s: bad or unknown entry %s\n", path, name);
        fclose(file);
        return -1;
      }
    }
    fclose(file);
  }
  plant_init(&plant, &params, start[0], start[1], start[2], 1e-3);
  return 0;
}

/* One byte's time on the wire at the baud rate the firmware set (10 bits a byte). */
/* One frame on the wire, in CPU cycles: a start bit, 5 to 8 data bits (UCSZ01:0), a parity
 * bit if UPM01 is set, one or two stop bits (USBS0), each bit 16 (8 with U2X0) x (UBRR+1). */
static avr_cycle_count_t byte_cycles(void) {
  unsigned ubrr = avr->data[REG_UBRR0L] | ((avr->data[REG_UBRR0H] & 0x0F) << 8);
  unsigned divisor = (avr->data[REG_UCSR0A] & 0x02) ? 8 : 16;  /* U2X0 */
  uint8_t ucsr0c = avr->data[REG_UCSR0C];
  unsigned bits = 1 + (5 + ((ucsr0c >> 1) & 3)) + ((ucsr0c >> 5) & 1) + 1 + ((ucsr0c >> 3) & 1);
  return (avr_cycle_count_t)bits * divisor * (ubrr + 1);
}

static void print_received(const pending_frame_t *frame, double taken_us) {
  printf("rx %.1f %lld ", frame->wire_us, frame->wall_ns);
  if (taken_us < 0) printf("- ");
  else printf("%.1f ", taken_us);
  for (size_t i = 0; i < frame->length; ++i) printf("%02x", frame->bytes[i]);
  printf("\n");
}

/* The firmware read bytes from UDR0: report the frames whose delimiter it has now taken. */
static void note_taken_bytes(void) {
  unsigned cursor = uart->input.read;
  if (cursor == last_read_cursor) return;
  taken_bytes += (cursor - last_read_cursor) & (uart_fifo_fifo_size - 1);
  last_read_cursor = cursor;
  while (pending_count && pending[pending_head].index <= taken_bytes) {
    print_received(&pending[pending_head], sim_us());
    pending_head = (pending_head + 1) % PENDING_FRAMES;
    --pending_count;
  }
}

/* A reset empties the UART: the frames it held were never taken. */
static void forget_the_uart(void) {
  for (; pending_count; --pending_count) {
    print_received(&pending[pending_head], -1);
    pending_head = (pending_head + 1) % PENDING_FRAMES;
  }
  taken_bytes = accepted_bytes;
  last_read_cursor = uart->input.read;
}

/* Put one byte on the wire, starting now. */
static void feed(avr_irq_t *uart_in, uint8_t byte) {
  unsigned write_cursor = uart->input.write;
  avr_raise_irq(uart_in, byte);
  int accepted = uart->input.write != write_cursor;
  if (accepted) ++accepted_bytes;
  if (byte != 0) {
    if (rx_length < sizeof(rx_frame)) rx_frame[rx_length++] = byte;
    return;
  }
  if (!rx_length) return;
  pending_frame_t frame = {sim_us() + byte_cycles() * 1e6 / avr->frequency, wall_ns(),
                           accepted_bytes, rx_length, {0}};
  memcpy(frame.bytes, rx_frame, rx_length);
  rx_length = 0;
  if (!accepted) {
    print_received(&frame, -1);
  } else if (pending_count < PENDING_FRAMES) {
    pending[(pending_head + pending_count++) % PENDING_FRAMES] = frame;
  }
}

/* Asked with FIONREAD, never by a read or poll that finds nothing: those wait for the
 * kernel's tty worker to pass on what the host wrote (n_tty's flush_work), a worker of
 * ordinary priority, so on a busy host the harness stalled behind it for up to 230 ms. */
static int host_bytes_waiting(void) {
  int count = 0;
  return ioctl(master_fd, FIONREAD, &count) == 0 && count > 0;
}

static avr_uart_t *find_uart(void) {
  for (avr_io_t *io = avr->io_port; io; io = io->next) {
    if (strcmp(io->kind, "uart") == 0 && ((avr_uart_t *)io)->name == '0') return (avr_uart_t *)io;
  }
  return NULL;
}

/* --eeprom FILE: the EEPROM survives the run, as a board's does a power cycle. Read at the
 * start (a missing file is an erased EEPROM), written again within a millisecond of the
 * firmware's time whenever it changes (a real EEPROM write survives any power cut: so does
 * this one a SIGKILL), through a file of its own renamed over it (never half written). */
static const char *eeprom_file = NULL;
#define EEPROM_BYTES 1024
static uint8_t eeprom_saved[EEPROM_BYTES];   /* what the file holds */
static avr_cycle_count_t next_eeprom_check = 0;

static int load_eeprom(void) {
  if (!eeprom_file) return 0;
  FILE *file = fopen(eeprom_file, "rb");
  if (!file) return 0;
  uint8_t bytes[EEPROM_BYTES];
  size_t length = fread(bytes, 1, sizeof(bytes), file);
  fclose(file);
  if (length != EEPROM_BYTES) {
    fprintf(stderr, "wmr_harness: %s holds %zu bytes, not the %d of an EEPROM image\n",
            eeprom_file, length, EEPROM_BYTES);
    return 2;
  }
  avr_eeprom_desc_t image = {.ee = bytes, .offset = 0, .size = EEPROM_BYTES};
  avr_ioctl(avr, AVR_IOCTL_EEPROM_SET, &image);
  return 0;
}

static void save_eeprom(void) {
  if (!eeprom_file) return;
  avr_eeprom_desc_t image = {.ee = NULL, .offset = 0, .size = EEPROM_BYTES};
  avr_ioctl(avr, AVR_IOCTL_EEPROM_GET, &image);
  char partial[4096];
  snprintf(partial, sizeof(partial), "%s.partial", eeprom_file);
  FILE *file = fopen(partial, "wb");
  int written = file && fwrite(image.ee, 1, EEPROM_BYTES, file) == EEPROM_BYTES;
  if (file && fclose(file) != 0) written = 0;
  if (!written || rename(partial, eeprom_file) != 0) {
    fprintf(stderr, "wmr_harness: cannot write %s\n", eeprom_file);
    return;
  }
  memcpy(eeprom_saved, image.ee, EEPROM_BYTES);
}

/* Save the EEPROM if the firmware has changed it (looked at once a millisecond). */
static void keep_eeprom(void) {
  if (!eeprom_file || avr->cycle < next_eeprom_check) return;
  next_eeprom_check = avr->cycle + avr->frequency / 1000;
  avr_eeprom_desc_t image = {.ee = NULL, .offset = 0, .size = EEPROM_BYTES};
  avr_ioctl(avr, AVR_IOCTL_EEPROM_GET, &image);
  if (memcmp(image.ee, eeprom_saved, EEPROM_BYTES) != 0) save_eeprom();
}

int main(int argc, char **argv) {
  if (argc < 3) {
    fprintf(stderr, "usage: %s FIRMWARE.elf LINK_PATH [--fast] [--driver pwm_dir|tb6612|"
            "l298n] [--robot FILE] [--eeprom FILE] [--pose-period-us N]\n", argv[0]);
    return 2;
  }
  link_path = argv[2];
  const char *robot_file = NULL;
  for (int i = 3; i < argc; ++i) {
    if (strcmp(argv[i], "--fast") == 0) fast = 1;
    else if (strcmp(argv[i], "--driver") == 0 && i + 1 < argc) {
      const char *name = argv[++i];
      if (strcmp(name, "pwm_dir") == 0) driver = DRIVER_PWM_DIR;
      else if (strcmp(name, "tb6612") == 0) driver = DRIVER_TB6612;
      else if (strcmp(name, "l298n") == 0) driver = DRIVER_L298N;
      else {
        fprintf(stderr, "wmr_harness: unknown driver %s (pwm_dir, tb6612, l298n)\n", name);
        return 2;
      }
    } else if (strcmp(argv[i], "--robot") == 0 && i + 1 < argc) {
      robot_file = argv[++i];
    } else if (strcmp(argv[i], "--eeprom") == 0 && i + 1 < argc) {
      eeprom_file = argv[++i];
    } else if (strcmp(argv[i], "--pose-period-us") == 0 && i + 1 < argc) {
      char *end = NULL;
      long period = strtol(argv[++i], &end, 10);
      if (*end != '\0' || period < STEP_US || period % STEP_US != 0) {
        fprintf(stderr, "wmr_harness: --pose-period-us must be a multiple of %d, got %s\n",
                STEP_US, argv[i]);
        return 2;
      }
      pose_every_steps = period / STEP_US;
    } else {
      fprintf(stderr, "wmr_harness: unknown argument %s\n", argv[i]);
      return 2;
    }
  }
  if (load_robot(robot_file) != 0) return 2;
  setvbuf(stdout, NULL, _IOLBF, 0);
  if (!fast && setpriority(PRIO_PROCESS, 0, -20) != 0) {
    fprintf(stderr, "wmr_harness: cannot raise its priority (%s): on a busy host, simulated "
            "time may fall behind (see the lag events)\n", strerror(errno));
  }
  elf_firmware_t firmware;
  memset(&firmware, 0, sizeof(firmware));
  if (elf_read_firmware(argv[1], &firmware) != 0) {
    fprintf(stderr, "wmr_harness: cannot read %s\n", argv[1]);
    return 2;
  }
  avr = avr_make_mcu_by_name("atmega328p");
  if (!avr) return 2;
  avr_init(avr);
  firmware.frequency = 16000000;
  avr_load_firmware(avr, &firmware);
  avr->log = LOG_ERROR;
  if (load_eeprom() != 0) return 2;
  if (eeprom_file) {                      /* what the file holds now: the start's image */
    avr_eeprom_desc_t image = {.ee = NULL, .offset = 0, .size = EEPROM_BYTES};
    avr_ioctl(avr, AVR_IOCTL_EEPROM_GET, &image);
    memcpy(eeprom_saved, image.ee, EEPROM_BYTES);
  }

  uint32_t flags = 0;
  avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags); /* no echo to stdout */
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                          uart_output, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                          uart_xon, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
                          uart_xoff, NULL);
  avr_irq_t *uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
  uart = find_uart();
  if (!uart) {
    fprintf(stderr, "wmr_harness: simavr has no UART0 for the atmega328p\n");
    return 2;
  }
  /* Encoders: A on PD2 (INT0) and PD3 (INT1), B on PC0 and PC1. */
  left.irq_a = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 2);
  left.irq_b = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('C'), 0);
  right.irq_a = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 3);
  right.irq_b = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('C'), 1);
  left.bit_a = 1 << 2; right.bit_a = 1 << 3; left.bit_b = 1 << 0; right.bit_b = 1 << 1;
  declare_encoder_levels();
  /* simavr 1.6 polls a level-triggered INTn at every cycle while its pin is low ("strict"
   * level triggering, its default), and its poll never looks at the sense mode again: one
   * started at power-on, before the firmware sets INT0/INT1 to any change, runs for as long
   * as the wheel rests with A low, at a cost of a third of the simulation's speed. The
   * firmware never uses level triggering; without the poll a low level raises INTn once. */
  avr_extint_set_strict_lvl_trig(avr, 0, 0);
  avr_extint_set_strict_lvl_trig(avr, 1, 0);
  for (int vector = 1; vector < NVECTORS; ++vector) {
    avr_irq_t *irq = avr_get_interrupt_irq(avr, (uint8_t)vector);
    if (irq) avr_irq_register_notify(irq + AVR_INT_IRQ_RUNNING, vector_running,
                                     (void *)(long)vector);
  }
  avr_register_io_write(avr, REG_GPIOR0, gpior0_write, NULL);
  avr_register_io_write(avr, REG_TCCR0B, tccr0b_write, NULL);
  avr_register_io_write(avr, REG_PORTB, portb_write, NULL);
  avr_register_io_write(avr, REG_OCR1AL, ocr_write, NULL);
  avr_register_io_write(avr, REG_OCR1BL, ocr_write, (void *)1);
  avr->avcc = avr->aref = 5000;   /* mV: the ADC's reference, AVCC */
  battery_adc = avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC2);
  avr_cycle_timer_register_usec(avr, STEP_US, motors, NULL);

  if (open_link() < 0) return 1;
  signal(SIGINT, on_signal);
  signal(SIGTERM, on_signal);
  signal(SIGUSR1, on_signal);
  signal(SIGUSR2, on_signal);
  signal(SIGPIPE, SIG_IGN);

  boot(MCUSR_PORF);
  long long start_ns = wall_ns();
  avr_cycle_count_t start_cycle = avr->cycle, next_poll = 0;
  int at_reset_vector = 1;
  while (!stopping) {
    int state = avr_run(avr);
    if (state == cpu_Done || state == cpu_Crashed) {
      fprintf(stderr, "wmr_harness: the firmware stopped (state %d)\n", state);
      break;
    }
    if (reset_requested) {
      reset_requested = 0;
      avr_reset(avr);
      avr_cycle_timer_register_usec(avr, STEP_US, motors, NULL); /* reset cleared the timers */
      boot(MCUSR_EXTRF);
      at_reset_vector = 1;
    } else if (avr->pc == 0 && !at_reset_vector) {
      /* A reset from inside: the hardware watchdog (simavr sets WDRF itself). */
      avr_cycle_timer_cancel(avr, motors, NULL);
      avr_cycle_timer_register_usec(avr, STEP_US, motors, NULL);
      boot(0);
      at_reset_vector = 1;
    } else if (avr->pc != 0) {
      at_reset_vector = 0;
    }
    if (stats_requested) {
      stats_requested = 0;
      print_stats();
      reset_profile();
    }
    note_taken_bytes();
    keep_eeprom();
    if (avr->cycle < next_poll) continue;
    avr_cycle_count_t frame = byte_cycles();
    uart->cycles_per_byte = frame;   /* simavr's own count has a parity bit too many */
    uint8_t byte;
    if (uart_ready && host_bytes_waiting() && read(master_fd, &byte, 1) == 1) {
      feed(uart_in, byte);
      /* Back to back at the wire's rate: the next byte starts as this one's stop bit ends. */
      next_poll = (next_poll && avr->cycle - next_poll < frame ? next_poll : avr->cycle) + frame;
    } else {
      next_poll = avr->cycle + frame;   /* an idle wire: look again a byte time later */
    }
    if (!fast) {
      double ahead = (avr->cycle - start_cycle) / (double)avr->frequency -
                     (wall_ns() - start_ns) * 1e-9;
      /* Never more than 0.2 ms ahead of the wall clock: bytes reach the host when they would. */
      if (ahead > 0.0002) usleep((useconds_t)(ahead * 1e6));
      note_lag(-ahead);
    }
  }
  note_lag(0.0);
  print_stats();
  save_eeprom();
  unlink(link_path);
  return 0;
}
