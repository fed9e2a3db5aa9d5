/* The serial protocol, firmware side (docs/PROTOCOL.md; Python twin: wmr_control/protocol.py).
 *
 * A frame is COBS(payload + CRC-16/CCITT-FALSE, little-endian) followed by 0x00, where the
 * payload is version, type, seq, body. Plain C, no Arduino headers: it is also compiled for
 * the host and tested there against protocol_vectors.txt.
 */
#ifndef WMR_PROTOCOL_H
#define WMR_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define WMR_PROTOCOL_VERSION 1
#define WMR_MAX_PAYLOAD 32
/* COBS adds one byte per 254 and the CRC two: a frame body never exceeds this. */
#define WMR_MAX_FRAME (WMR_MAX_PAYLOAD + 2 + 2)

enum wmr_type {
  WMR_SET_DUTY = 0x01,       /* int16 left, int16 right, 1/10000 of full duty */
  WMR_SET_TELEMETRY = 0x02,  /* uint16 rate [Hz], 0 = off */
  WMR_SET_WATCHDOG = 0x03,   /* uint16 timeout [ms] */
  WMR_ESTOP = 0x04,          /* uint8 1 = engage, 0 = release */
  WMR_PING = 0x05,           /* uint32 token */
  WMR_HELLO_REQUEST = 0x06,  /* no body */
  WMR_HELLO = 0x81,          /* uint8 version, uint16 rate, uint16 watchdog, uint8 driver */
  WMR_TELEMETRY = 0x82,      /* see docs/PROTOCOL.md */
  WMR_PONG = 0x85            /* uint32 token */
};

enum wmr_flags { WMR_FLAG_WATCHDOG = 0x01, WMR_FLAG_ESTOP = 0x02, WMR_FLAG_FRAME_ERROR = 0x04 };

uint16_t wmr_crc16(const uint8_t *data, size_t length);

/* COBS of `length` bytes into `out` (no delimiter); returns the encoded length. */
size_t wmr_cobs_encode(const uint8_t *in, size_t length, uint8_t *out);

/* Inverse of wmr_cobs_encode; returns the decoded length, or -1 if malformed or too long. */
int wmr_cobs_decode(const uint8_t *in, size_t length, uint8_t *out, size_t out_max);

/* A whole frame (CRC, COBS, delimiter) for `payload`; returns its length (<= WMR_MAX_FRAME+1). */
size_t wmr_frame_encode(const uint8_t *payload, size_t length, uint8_t *out);

/* Expected body length of a message type, or -1 for an unknown type. */
int wmr_body_length(uint8_t type);

typedef struct {
  uint8_t buffer[WMR_MAX_FRAME];
  uint8_t length;
  uint8_t overflow;
  uint16_t errors; /* malformed frames seen (bad COBS, CRC, version, type, length) */
} wmr_decoder;

void wmr_decoder_init(wmr_decoder *decoder);

/* Feed one received byte. When it completes a valid frame, copies the payload (version,
 * type, seq, body) into `payload` (WMR_MAX_PAYLOAD bytes) and returns its length; otherwise
 * returns 0. Malformed frames are counted and dropped, never returned. */
int wmr_decoder_feed(wmr_decoder *decoder, uint8_t byte, uint8_t *payload);

#ifdef __cplusplus
}
#endif

#endif
