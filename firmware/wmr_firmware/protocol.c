/* The serial protocol, firmware side: see protocol.h. */
#include "protocol.h"

#include <string.h>

#ifdef __AVR__
#include <avr/pgmspace.h>
#define TABLE_READ(table, index) pgm_read_dword(&(table)[index])
#else
#define PROGMEM
#define TABLE_READ(table, index) ((table)[index])
#endif

/* Half-byte table of the reflected polynomial 0xEDB88320: 64 bytes of flash instead of the
 * 1 KB of a full table, at two lookups per byte. */
static const uint32_t CRC32_NIBBLE[16] PROGMEM = {
  0x00000000UL, 0x1DB71064UL, 0x3B6E20C8UL, 0x26D930ACUL, 0x76DC4190UL, 0x6B6B51F4UL,
  0x4DB26158UL, 0x5005713CUL, 0xEDB88320UL, 0xF00F9344UL, 0xD6D6A3E8UL, 0xCB61B38CUL,
  0x9B64C2B0UL, 0x86D3D2D4UL, 0xA00AE278UL, 0xBDBDF21CUL};

uint32_t wmr_crc32(const uint8_t *data, size_t length) {
  uint32_t crc = 0xFFFFFFFFUL;
  for (size_t i = 0; i < length; ++i) {
    crc ^= data[i];
    crc = (crc >> 4) ^ TABLE_READ(CRC32_NIBBLE, crc & 0x0F);
    crc = (crc >> 4) ^ TABLE_READ(CRC32_NIBBLE, crc & 0x0F);
  }
  return crc ^ 0xFFFFFFFFUL;
}

size_t wmr_cobs_encode(const uint8_t *in, size_t length, uint8_t *out) {
  size_t code_at = 0, written = 1;
  uint8_t code = 1;
  for (size_t i = 0; i < length; ++i) {
    if (in[i] == 0) {
      out[code_at] = code;
      code_at = written++;
      code = 1;
    } else {
      out[written++] = in[i];
      if (++code == 0xFF) {
        out[code_at] = code;
        code_at = written++;
        code = 1;
      }
    }
  }
  out[code_at] = code;
  return written;
}

int wmr_cobs_decode(const uint8_t *in, size_t length, uint8_t *out, size_t out_max) {
  size_t index = 0, written = 0;
  while (index < length) {
    uint8_t code = in[index];
    if (code == 0 || index + code > length) return -1;
    for (size_t i = index + 1; i < index + code; ++i) {
      if (in[i] == 0 || written >= out_max) return -1;
      out[written++] = in[i];
    }
    index += code;
    if (code < 0xFF && index < length) {
      if (written >= out_max) return -1;
      out[written++] = 0;
    }
  }
  return (int)written;
}

size_t wmr_frame_encode(const uint8_t *payload, size_t length, uint8_t *out) {
  uint8_t raw[WMR_MAX_PAYLOAD + WMR_CRC_BYTES];
  if (length > WMR_MAX_PAYLOAD) return 0;
  memcpy(raw, payload, length);
  uint32_t crc = wmr_crc32(payload, length);
  for (uint8_t i = 0; i < WMR_CRC_BYTES; ++i) raw[length + i] = (uint8_t)(crc >> (8 * i));
  out[0] = 0;
  size_t encoded = wmr_cobs_encode(raw, length + WMR_CRC_BYTES, out + 1);
  out[encoded + 1] = 0;
  return encoded + 2;
}

int wmr_body_length(uint8_t type) {
  switch (type) {
    case WMR_SET_DUTY: return 4;
    case WMR_SET_TELEMETRY: return 2;
    case WMR_SET_WATCHDOG: return 2;
    case WMR_ESTOP: return 1;
    case WMR_PING: return 4;
    case WMR_HELLO_REQUEST: return 0;
    case WMR_SET_STOP_MODE: return 1;
    case WMR_HELLO: return 15;
    case WMR_TELEMETRY: return 24;
    case WMR_PONG: return 8;
    case WMR_NACK: return 3;
    default: return -1;
  }
}

int wmr_frame_decode(const uint8_t *frame, size_t length, uint8_t *payload) {
  uint8_t raw[WMR_MAX_PAYLOAD + WMR_CRC_BYTES];
  int decoded = wmr_cobs_decode(frame, length, raw, sizeof(raw));
  if (decoded < WMR_HEADER + WMR_CRC_BYTES) return -1;
  int payload_length = decoded - WMR_CRC_BYTES;
  /* The length byte must agree with the frame's size and with the type: an insertion,
   * deletion or splice fails here before the CRC is even looked at. */
  if (raw[3] != payload_length - WMR_HEADER) return -1;
  if (wmr_body_length(raw[1]) != raw[3]) return -1;
  uint32_t crc = 0;
  for (uint8_t i = 0; i < WMR_CRC_BYTES; ++i) {
    crc |= (uint32_t)raw[payload_length + i] << (8 * i);
  }
  if (wmr_crc32(raw, (size_t)payload_length) != crc) return -1;
  if (raw[0] != WMR_PROTOCOL_VERSION) return -1;
  memcpy(payload, raw, (size_t)payload_length);
  return payload_length;
}

void wmr_decoder_init(wmr_decoder *decoder) {
  memset(decoder, 0, sizeof(*decoder));
}

int wmr_decoder_feed(wmr_decoder *decoder, uint8_t byte, uint8_t *payload) {
  if (byte != 0) {
    if (decoder->length < sizeof(decoder->buffer)) {
      decoder->buffer[decoder->length++] = byte;
    } else {
      decoder->overflow = 1;
    }
    return 0;
  }
  if (decoder->length == 0 && !decoder->overflow) return 0; /* idle or leading delimiter */
  int length = decoder->overflow ? -1 : wmr_frame_decode(decoder->buffer, decoder->length,
                                                         payload);
  decoder->length = 0;
  decoder->overflow = 0;
  if (length > 0) return length;
  if (decoder->errors != 0xFFFFFFFFUL) decoder->errors++;
  return 0;
}
