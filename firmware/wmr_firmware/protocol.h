/* The serial protocol, firmware side (docs/PROTOCOL.md; Python twin: wmr_control/io/protocol.py).
 *
 * On the wire a frame is 0x00, COBS(payload + CRC-32 little-endian), 0x00, where the payload
 * is version, type, seq, length, body. The leading 0x00 ends whatever half frame came before
 * (a reset mid-frame, a host that died mid-write), so that it cannot swallow this one.
 * Plain C, no Arduino headers: it is also compiled for the host and tested there against
 * protocol_vectors.txt and a fuzzer.
 */
#ifndef WMR_PROTOCOL_H
#define WMR_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define WMR_PROTOCOL_VERSION 2
#define WMR_HEADER 4                                   /* version, type, seq, length */
#define WMR_MAX_BODY 24
#define WMR_MAX_PAYLOAD (WMR_HEADER + WMR_MAX_BODY)
#define WMR_CRC_BYTES 4
/* COBS adds one byte per 254 (here: one), the CRC four, the delimiters two. */
#define WMR_MAX_ENCODED (WMR_MAX_PAYLOAD + WMR_CRC_BYTES + 1)
#define WMR_MAX_FRAME (WMR_MAX_ENCODED + 2)

enum wmr_type {
  WMR_SET_DUTY = 0x01,       /* int16 left, int16 right, 1/10000 of full duty: motion */
  WMR_SET_TELEMETRY = 0x02,  /* uint16 rate [Hz], 0 = off */
  WMR_SET_WATCHDOG = 0x03,   /* uint16 timeout [ms] */
  WMR_ESTOP = 0x04,          /* uint8 1 = engage, 0 = release */
  WMR_PING = 0x05,           /* uint32 token */
  WMR_HELLO_REQUEST = 0x06,  /* no body */
  WMR_SET_STOP_MODE = 0x07,  /* uint8 0 = coast, 1 = brake */
  WMR_HELLO = 0x81,          /* see docs/PROTOCOL.md */
  WMR_TELEMETRY = 0x82,      /* see docs/PROTOCOL.md */
  WMR_PONG = 0x85,           /* uint32 token, uint32 micros (the firmware's clock) */
  WMR_NACK = 0x86            /* uint8 type, uint8 seq, uint8 reason */
};

enum wmr_flags {
  WMR_FLAG_WATCHDOG = 0x01,      /* no SET_DUTY within the timeout (and at boot): motors off */
  WMR_FLAG_ESTOP = 0x02,         /* e-stop engaged: motors off until released */
  WMR_FLAG_FRAME_ERROR = 0x04,   /* a malformed or robot-typed frame since the last telemetry */
  WMR_FLAG_UNCONFIGURED = 0x08,  /* no SET_WATCHDOG since boot */
  WMR_FLAG_REPLY_DROPPED = 0x10  /* a reply was dropped by the rate limit since the last one */
};

enum wmr_nack_reason { WMR_NACK_OUT_OF_RANGE = 1, WMR_NACK_UNSUPPORTED = 2 };

/* CRC-32/ISO-HDLC (zlib's crc32): reflected 0x04C11DB7, init and final XOR 0xFFFFFFFF. */
uint32_t wmr_crc32(const uint8_t *data, size_t length);

/* COBS of `length` bytes into `out` (no delimiter); returns the encoded length. */
size_t wmr_cobs_encode(const uint8_t *in, size_t length, uint8_t *out);

/* Inverse of wmr_cobs_encode; returns the decoded length, or -1 if malformed or too long. */
int wmr_cobs_decode(const uint8_t *in, size_t length, uint8_t *out, size_t out_max);

/* A whole frame (0x00, COBS of payload + CRC, 0x00) for `payload`; returns its length
 * (at most WMR_MAX_FRAME), or 0 if the payload is too long. */
size_t wmr_frame_encode(const uint8_t *payload, size_t length, uint8_t *out);

/* Expected body length of a message type, or -1 for an unknown type. */
int wmr_body_length(uint8_t type);

/* Decode one frame's bytes between delimiters: COBS, then the length byte against the
 * frame's size and the type's body length, then the CRC, then the version. Returns the
 * payload length (copied into `payload`, WMR_MAX_PAYLOAD bytes), or -1 if invalid. */
int wmr_frame_decode(const uint8_t *frame, size_t length, uint8_t *payload);

typedef struct {
  uint8_t buffer[WMR_MAX_ENCODED];
  uint8_t length;
  uint8_t overflow;
  uint32_t errors; /* malformed frames seen (bad COBS, length, CRC, version, type); saturates */
} wmr_decoder;

void wmr_decoder_init(wmr_decoder *decoder);

/* Feed one received byte. When it completes a valid frame, copies the payload (version,
 * type, seq, length, body) into `payload` (WMR_MAX_PAYLOAD bytes) and returns its length;
 * otherwise returns 0. Malformed frames are counted and dropped, never returned. */
int wmr_decoder_feed(wmr_decoder *decoder, uint8_t byte, uint8_t *payload);

#ifdef __cplusplus
}
#endif

#endif
