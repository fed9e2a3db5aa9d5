/* The serial protocol, firmware side: see protocol.h. */
#include "protocol.h"

#include <string.h>

uint16_t wmr_crc16(const uint8_t *data, size_t length) {
  uint16_t crc = 0xFFFF;
  for (size_t i = 0; i < length; ++i) {
    crc ^= (uint16_t)data[i] << 8;
    for (uint8_t bit = 0; bit < 8; ++bit) {
      crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
    }
  }
  return crc;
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
  uint8_t raw[WMR_MAX_PAYLOAD + 2];
  if (length > WMR_MAX_PAYLOAD) return 0;
  memcpy(raw, payload, length);
  uint16_t crc = wmr_crc16(payload, length);
  raw[length] = (uint8_t)(crc & 0xFF);
  raw[length + 1] = (uint8_t)(crc >> 8);
  size_t encoded = wmr_cobs_encode(raw, length + 2, out);
  out[encoded] = 0;
  return encoded + 1;
}

int wmr_body_length(uint8_t type) {
  switch (type) {
    case WMR_SET_DUTY: return 4;
    case WMR_SET_TELEMETRY: return 2;
    case WMR_SET_WATCHDOG: return 2;
    case WMR_ESTOP: return 1;
    case WMR_PING: return 4;
    case WMR_HELLO_REQUEST: return 0;
    case WMR_HELLO: return 6;
    case WMR_TELEMETRY: return 20;
    case WMR_PONG: return 4;
    default: return -1;
  }
}

void wmr_decoder_init(wmr_decoder *decoder) {
  memset(decoder, 0, sizeof(*decoder));
}

static int finish(wmr_decoder *decoder, uint8_t *payload) {
  uint8_t raw[WMR_MAX_PAYLOAD + 2];
  int length = decoder->overflow ? -1 : wmr_cobs_decode(decoder->buffer, decoder->length, raw,
                                                        sizeof(raw));
  decoder->length = 0;
  decoder->overflow = 0;
  if (length < 5) goto bad;
  {
    uint16_t crc = (uint16_t)raw[length - 2] | ((uint16_t)raw[length - 1] << 8);
    int payload_length = length - 2;
    if (wmr_crc16(raw, (size_t)payload_length) != crc) goto bad;
    if (raw[0] != WMR_PROTOCOL_VERSION) goto bad;
    if (wmr_body_length(raw[1]) != payload_length - 3) goto bad;
    memcpy(payload, raw, (size_t)payload_length);
    return payload_length;
  }
bad:
  decoder->errors++;
  return 0;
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
  if (decoder->length == 0 && !decoder->overflow) return 0; /* idle delimiters */
  return finish(decoder, payload);
}
