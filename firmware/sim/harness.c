/* wmr_harness: run the firmware in simavr with its UART on a pseudo-terminal and two
 * simulated DC motors with encoders, in real time.
 *
 *   wmr_harness build/wmr_firmware.elf /tmp/wmr_link [--fast]
 *
 * The link path (a symlink to the pty's slave side) is an argument, so tests can run side by
 * side. Motors: the duty the firmware applies is read from Timer0's compare registers and the
 * direction pins (simavr 1.6 does not model Arduino's phase-correct PWM on Timer1/2, and
 * reading the registers is exact anyway); each wheel follows a first-order model
 * w' = (duty * w_no_load - w) / tau, and quadrature edges of its angle are fed back to the
 * encoder pins, one edge at most every 50 us so that no interrupt is lost.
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
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "avr_ioport.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_time.h"

/* ATmega328P data-space addresses (datasheet, register summary). */
#define REG_PORTB 0x25
#define REG_PORTD 0x2B
#define REG_TCCR0A 0x44
#define REG_OCR0A 0x47
#define REG_OCR0B 0x48

#define NO_LOAD_RAD_S 20.94   /* 200 rpm: the Pololu 37D 50:1 at 12 V */
#define TAU_S 0.15            /* a loaded wheel's time constant */
#define EDGES_PER_REV 1600.0  /* both edges of channel A: 64 CPR x 50 / 2 */
#define STEP_US 50

typedef struct {
  double speed, angle;   /* rad/s, rad */
  long edges;            /* edges fed to the firmware so far (signed) */
  int a, b;              /* channel levels */
  avr_irq_t *irq_a, *irq_b;
} wheel_t;

static avr_t *avr;
static int master_fd = -1;
static const char *link_path;
static volatile sig_atomic_t stopping = 0;
static int uart_ready = 1;
static wheel_t left, right;
static int fast = 0;

static void on_signal(int signum) { (void)signum; stopping = 1; }

static void uart_output(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq; (void)param;
  uint8_t byte = (uint8_t)value;
  if (write(master_fd, &byte, 1) < 0 && errno != EAGAIN) { /* nobody reading: drop it */ }
}
static void uart_xon(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq; (void)value; (void)param; uart_ready = 1;
}
static void uart_xoff(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq; (void)value; (void)param; uart_ready = 0;
}

/* Duty in [-1, 1] of one motor: magnitude from Timer0 (or the pin level when the PWM output is
 * disconnected, as analogWrite does for 0 and 255), sign from the two direction pins. */
static double duty(int compare_bit, uint8_t ocr, int pwm_port_bit, int in1, int in2) {
  uint8_t tccr0a = avr->data[REG_TCCR0A];
  double magnitude;
  if (tccr0a & (1 << compare_bit)) magnitude = (ocr + 1) / 256.0;
  else magnitude = (avr->data[REG_PORTD] >> pwm_port_bit) & 1 ? 1.0 : 0.0;
  if (in1 && !in2) return magnitude;
  if (in2 && !in1) return -magnitude;
  return 0.0; /* brake or coast */
}

static void feed_encoder(wheel_t *wheel) {
  long target = (long)floor(wheel->angle / (2 * M_PI) * EDGES_PER_REV);
  if (target == wheel->edges) return;
  int forward = target > wheel->edges;
  /* Firmware: on an A edge, A == B counts down, A != B counts up. */
  wheel->a = !wheel->a;
  wheel->b = forward ? !wheel->a : wheel->a;
  avr_raise_irq(wheel->irq_b, wheel->b);
  avr_raise_irq(wheel->irq_a, wheel->a);
  wheel->edges += forward ? 1 : -1;
}

static void step_wheel(wheel_t *wheel, double u, double dt) {
  wheel->speed += dt * (u * NO_LOAD_RAD_S - wheel->speed) / TAU_S;
  wheel->angle += dt * wheel->speed;
  feed_encoder(wheel);
}

static avr_cycle_count_t motors(struct avr_t *a, avr_cycle_count_t when, void *param) {
  (void)a; (void)param;
  uint8_t portd = avr->data[REG_PORTD], portb = avr->data[REG_PORTB];
  /* Left: PWM pin 5 = OC0B (COM0B1 = bit 5 of TCCR0A, PD5), IN1 = pin 7 (PD7), IN2 = 8 (PB0).
   * Right: PWM pin 6 = OC0A (COM0A1 = bit 7, PD6), IN1 = pin 9 (PB1), IN2 = pin 10 (PB2). */
  double u_left = duty(5, avr->data[REG_OCR0B], 5, (portd >> 7) & 1, portb & 1);
  double u_right = duty(7, avr->data[REG_OCR0A], 6, (portb >> 1) & 1, (portb >> 2) & 1);
  step_wheel(&left, u_left, STEP_US * 1e-6);
  step_wheel(&right, u_right, STEP_US * 1e-6);
  return when + avr_usec_to_cycles(avr, STEP_US);
}

static double wall_s(void) {
  struct timespec now;
  clock_gettime(CLOCK_MONOTONIC, &now);
  return now.tv_sec + now.tv_nsec * 1e-9;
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

int main(int argc, char **argv) {
  if (argc < 3) {
    fprintf(stderr, "usage: %s FIRMWARE.elf LINK_PATH [--fast]\n", argv[0]);
    return 2;
  }
  link_path = argv[2];
  fast = argc > 3 && strcmp(argv[3], "--fast") == 0;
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

  uint32_t flags = 0;
  avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags); /* no echo to stdout */
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                          uart_output, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                          uart_xon, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
                          uart_xoff, NULL);
  avr_irq_t *uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
  /* Encoders: A on PD2 (INT0) and PD3 (INT1), B on PC0 and PC1. */
  left.irq_a = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 2);
  left.irq_b = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('C'), 0);
  right.irq_a = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 3);
  right.irq_b = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('C'), 1);
  avr_cycle_timer_register_usec(avr, STEP_US, motors, NULL);

  if (open_link() < 0) return 1;
  signal(SIGINT, on_signal);
  signal(SIGTERM, on_signal);
  signal(SIGPIPE, SIG_IGN);

  double start = wall_s();
  avr_cycle_count_t next_poll = 0;
  while (!stopping) {
    int state = avr_run(avr);
    if (state == cpu_Done || state == cpu_Crashed) {
      fprintf(stderr, "wmr_harness: the firmware stopped (state %d)\n", state);
      break;
    }
    if (avr->cycle < next_poll) continue;
    next_poll = avr->cycle + avr_usec_to_cycles(avr, 100);
    uint8_t byte;
    while (uart_ready && read(master_fd, &byte, 1) == 1) avr_raise_irq(uart_in, byte);
    if (!fast) {
      double ahead = avr->cycle / 16e6 - (wall_s() - start);
      if (ahead > 0.001) usleep((useconds_t)(ahead * 1e6));
    }
  }
  unlink(link_path);
  return 0;
}
