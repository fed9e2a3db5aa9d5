/* The false-accept fuzzer of the frame decoder (C side; the Python side reads what --emit
 * writes and runs its own decoder on the very same bytes: bench/bench_fuzz.py).
 *
 *   fuzz_decoder SEED COUNT [--emit]
 *
 * Each trial makes one or two random valid frames (random type, seq and body), mutates them
 * once: 1 to 8 bit flips, 1 to 4 byte substitutions, insertions or deletions, or a splice of
 * the head of one frame onto the tail of another, and feeds the result to a fresh decoder. A
 * false accept is a decoded payload that is not one of the trial's source payloads. With
 * --emit, each trial is written to stdout as: u8 source count, then per source u8 length and
 * the payload, then u8 length and the mutated bytes. The summary goes to stderr:
 *   trials N mutated M c_accepted A c_false_accepts F
 * Exit status 1 if F > 0.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "protocol.h"

static uint64_t state;
static uint64_t next(void) { /* splitmix64 */
  uint64_t z = (state += 0x9E3779B97F4A7C15ULL);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  return z ^ (z >> 31);
}
static unsigned below(unsigned n) { return (unsigned)(next() % n); }

static const uint8_t TYPES[] = {WMR_SET_DUTY, WMR_SET_TELEMETRY, WMR_SET_WATCHDOG, WMR_ESTOP,
                                WMR_PING, WMR_HELLO_REQUEST, WMR_SET_STOP_MODE, WMR_HELLO,
                                WMR_TELEMETRY, WMR_PONG, WMR_NACK};

static size_t random_frame(uint8_t *payload, size_t *payload_length, uint8_t *frame) {
  uint8_t type = TYPES[below(sizeof(TYPES))];
  size_t body = (size_t)wmr_body_length(type);
  payload[0] = WMR_PROTOCOL_VERSION;
  payload[1] = type;
  payload[2] = (uint8_t)next();
  payload[3] = (uint8_t)body;
  for (size_t i = 0; i < body; ++i) {
    /* Small fields are often zero in real traffic: that is what COBS has to encode. */
    payload[WMR_HEADER + i] = below(4) == 0 ? 0 : (uint8_t)next();
  }
  *payload_length = WMR_HEADER + body;
  return wmr_frame_encode(payload, *payload_length, frame);
}

/* Mutate `in` (n bytes) into `out`; returns the new length (at most 255). */
static size_t mutate(const uint8_t *in, size_t n, const uint8_t *other, size_t other_n,
                     uint8_t *out, int *spliced) {
  size_t length = n;
  memcpy(out, in, n);
  *spliced = 0;
  switch (below(5)) {
    case 0: { /* bit flips */
      unsigned flips = 1 + below(8);
      for (unsigned i = 0; i < flips; ++i) out[below((unsigned)length)] ^= (uint8_t)(1u << below(8));
      break;
    }
    case 1: { /* substitutions */
      unsigned count = 1 + below(4);
      for (unsigned i = 0; i < count; ++i) out[below((unsigned)length)] = (uint8_t)next();
      break;
    }
    case 2: { /* insertions */
      unsigned count = 1 + below(4);
      for (unsigned i = 0; i < count && length < 255; ++i) {
        size_t at = below((unsigned)length + 1);
        memmove(out + at + 1, out + at, length - at);
        out[at] = (uint8_t)next();
        length++;
      }
      break;
    }
    case 3: { /* deletions */
      unsigned count = 1 + below(4);
      for (unsigned i = 0; i < count && length > 1; ++i) {
        size_t at = below((unsigned)length);
        memmove(out + at, out + at + 1, length - at - 1);
        length--;
      }
      break;
    }
    default: { /* splice: a head of this frame, a tail of the other */
      size_t head = below((unsigned)n + 1), tail = below((unsigned)other_n + 1);
      memcpy(out, in, head);
      memcpy(out + head, other + other_n - tail, tail);
      length = head + tail;
      *spliced = 1;
      break;
    }
  }
  return length;
}

int main(int argc, char **argv) {
  if (argc < 3) {
    fprintf(stderr, "usage: %s SEED COUNT [--emit]\n", argv[0]);
    return 2;
  }
  state = strtoull(argv[1], NULL, 10);
  long count = strtol(argv[2], NULL, 10);
  int emit = argc > 3 && strcmp(argv[3], "--emit") == 0;
  long mutated = 0, accepted = 0, false_accepts = 0;
  uint8_t payload[2][WMR_MAX_PAYLOAD], frame[2][WMR_MAX_FRAME], stream[512];
  uint8_t decoded[WMR_MAX_PAYLOAD];
  size_t payload_length[2], frame_length[2];
  for (long trial = 0; trial < count; ++trial) {
    frame_length[0] = random_frame(payload[0], &payload_length[0], frame[0]);
    frame_length[1] = random_frame(payload[1], &payload_length[1], frame[1]);
    int spliced;
    size_t n = mutate(frame[0], frame_length[0], frame[1], frame_length[1], stream, &spliced);
    int sources = spliced ? 2 : 1;
    if (n != frame_length[0] || memcmp(stream, frame[0], n) != 0) mutated++;
    wmr_decoder decoder;
    wmr_decoder_init(&decoder);
    for (size_t i = 0; i < n; ++i) {
      int got = wmr_decoder_feed(&decoder, stream[i], decoded);
      if (got <= 0) continue;
      accepted++;
      int known = 0;
      for (int s = 0; s < sources; ++s) {
        known |= (size_t)got == payload_length[s] && memcmp(decoded, payload[s], (size_t)got) == 0;
      }
      if (!known) false_accepts++;
    }
    if (emit) {
      putchar(sources);
      for (int s = 0; s < sources; ++s) {
        putchar((int)payload_length[s]);
        fwrite(payload[s], 1, payload_length[s], stdout);
      }
      putchar((int)n);
      fwrite(stream, 1, n, stdout);
    }
  }
  fflush(stdout);
  fprintf(stderr, "trials %ld mutated %ld c_accepted %ld c_false_accepts %ld\n", count, mutated,
          accepted, false_accepts);
  return false_accepts ? 1 : 0;
}
