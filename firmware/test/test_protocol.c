/* Host tests of the firmware's codec: the shared vectors, then random and truncated input.
 * Usage: test_protocol protocol_vectors.txt   (prints "N passed, M failed") */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "protocol.h"

static int passed, failed;

static void check(int ok, const char *what, const char *name) {
  if (ok) {
    passed++;
  } else {
    failed++;
    printf("FAIL %s: %s\n", name, what);
  }
}

static size_t unhex(const char *text, uint8_t *out) {
  size_t n = strlen(text) / 2;
  for (size_t i = 0; i < n; ++i) {
    unsigned value;
    sscanf(text + 2 * i, "%2x", &value);
    out[i] = (uint8_t)value;
  }
  return n;
}

static uint32_t rng_state = 20261212u;
static uint32_t rng(void) { /* xorshift32, seeded: the same bytes on every run */
  rng_state ^= rng_state << 13;
  rng_state ^= rng_state >> 17;
  rng_state ^= rng_state << 5;
  return rng_state;
}

int main(int argc, char **argv) {
  if (argc != 2) {
    fprintf(stderr, "usage: %s protocol_vectors.txt\n", argv[0]);
    return 2;
  }
  FILE *file = fopen(argv[1], "r");
  if (!file) {
    perror(argv[1]);
    return 2;
  }
  check(wmr_crc32((const uint8_t *)"123456789", 9) == 0xCBF43926UL, "check value", "crc32");
  char line[512], name[64], in_hex[200], out_hex[200];
  uint8_t valid_frames[16][WMR_MAX_FRAME + 1];
  size_t valid_lengths[16], valid_count = 0;
  while (fgets(line, sizeof(line), file)) {
    if (line[0] == '#' || sscanf(line, "%63s %199s %199s", name, in_hex, out_hex) != 3) continue;
    uint8_t in[100], expected[100], out[100], back[100], payload[WMR_MAX_PAYLOAD];
    size_t in_length = unhex(in_hex, in), expected_length = unhex(out_hex, expected);
    if (strncmp(name, "cobs_", 5) == 0) {
      size_t n = wmr_cobs_encode(in, in_length, out);
      out[n++] = 0;
      check(n == expected_length && memcmp(out, expected, n) == 0, "encode", name);
      int m = wmr_cobs_decode(expected, expected_length - 1, back, sizeof(back));
      check(m == (int)in_length && memcmp(back, in, in_length) == 0, "decode", name);
    } else {
      size_t n = wmr_frame_encode(in, in_length, out);
      check(n == expected_length && memcmp(out, expected, n) == 0, "frame encode", name);
      wmr_decoder decoder;
      wmr_decoder_init(&decoder);
      int got = 0;
      for (size_t i = 0; i < expected_length; ++i) {
        int n_out = wmr_decoder_feed(&decoder, expected[i], payload);
        if (n_out) got = n_out;
      }
      check(got == (int)in_length && memcmp(payload, in, in_length) == 0, "frame decode", name);
      if (valid_count < 16) {
        memcpy(valid_frames[valid_count], expected, expected_length);
        valid_lengths[valid_count++] = expected_length;
      }
    }
  }
  fclose(file);

  /* Random bytes: never a false frame, never a crash. */
  wmr_decoder decoder;
  wmr_decoder_init(&decoder);
  uint8_t payload[WMR_MAX_PAYLOAD];
  long accepted = 0;
  for (long i = 0; i < 2000000; ++i) {
    uint8_t byte = (uint8_t)(rng() & 0xFF);
    if ((rng() & 0x3F) == 0) byte = 0; /* delimiters now and then */
    if (wmr_decoder_feed(&decoder, byte, payload) > 0) accepted++;
  }
  check(accepted == 0, "random input produced a frame", "fuzz_random");
  check(decoder.errors > 1000, "random input counted as errors", "fuzz_random");

  /* Truncated and corrupted frames: dropped and counted; the next good frame still decodes. */
  long recovered = 0, sent = 0;
  wmr_decoder_init(&decoder);
  for (int round = 0; round < 20000; ++round) {
    size_t k = rng() % valid_count;
    uint8_t frame[WMR_MAX_FRAME + 1];
    memcpy(frame, valid_frames[k], valid_lengths[k]);
    size_t cut = 1 + rng() % (valid_lengths[k] - 1);
    if (rng() & 1) {
      frame[rng() % (valid_lengths[k] - 1)] ^= (uint8_t)(1 + rng() % 255); /* corrupt a byte */
      cut = valid_lengths[k] - 1;
    }
    for (size_t i = 0; i < cut; ++i) {
      if (frame[i] != 0 && wmr_decoder_feed(&decoder, frame[i], payload) > 0) accepted++;
    }
    wmr_decoder_feed(&decoder, 0, payload); /* end the damaged frame */
    k = rng() % valid_count;
    int got = 0;
    for (size_t i = 0; i < valid_lengths[k]; ++i) got = wmr_decoder_feed(&decoder, valid_frames[k][i], payload);
    sent++;
    if (got > 0) recovered++;
  }
  check(accepted == 0, "a damaged frame was accepted", "fuzz_truncated");
  check(recovered == sent, "a good frame after a damaged one was lost", "fuzz_truncated");
  printf("%d passed, %d failed\n", passed, failed);
  return failed ? 1 : 0;
}
