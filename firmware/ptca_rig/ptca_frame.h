/*
 * ptca_frame.h - the rig serial protocol (version 1) in plain C: COBS, CRC-16/CCITT-FALSE,
 * pack/unpack of every frame type.  No Arduino dependencies; compiles as C99 and C++.
 *
 * The layouts must match actuator/protocol.py (LAYOUTS) byte for byte; tests/test_firmware.py
 * checks that on many random frames through firmware/native/ptca_codec.c.  docs/protocol.md
 * documents every byte.
 *
 * Wire frame:  COBS( version u8 | type u8 | seq u16 | body | crc u16 ) 0x00, little-endian,
 * floats IEEE-754 binary32, crc over version..body.
 */
#ifndef PTCA_FRAME_H
#define PTCA_FRAME_H

#include <stddef.h>
#include <stdint.h>
#include <string.h>

#ifdef __cplusplus
extern "C" {
#endif

#define PTCA_PROTOCOL_VERSION 1
#define PTCA_HEADER_SIZE 4
#define PTCA_CRC_SIZE 2
#define PTCA_MAX_BODY 59            /* HELLO_REPLY */
#define PTCA_MAX_PAYLOAD (PTCA_HEADER_SIZE + PTCA_MAX_BODY + PTCA_CRC_SIZE)
#define PTCA_MAX_ENCODED (PTCA_MAX_PAYLOAD + 1) /* COBS adds 1 byte below 254; no delimiter */
#define PTCA_MAX_WIRE (PTCA_MAX_ENCODED + 1)    /* with the 0x00 delimiter */
#define PTCA_STR_LEN 16
#define PTCA_WATCHDOG_MS 250

/* Frame types: bit 7 set = rig -> host. */
enum {
    PTCA_HELLO = 0x01, PTCA_SET_PRESSURE = 0x02, PTCA_STAGE_TARGET = 0x03, PTCA_STOP = 0x04,
    PTCA_HEARTBEAT = 0x05, PTCA_HELLO_REPLY = 0x81, PTCA_SAMPLE = 0x82, PTCA_RIG_HEARTBEAT = 0x83,
    PTCA_ACK = 0x84, PTCA_ERROR = 0x85
};

/* Status bits (SAMPLE.status, RIG_HEARTBEAT.status). */
enum {
    PTCA_ST_WATCHDOG_TRIPPED = 1u << 0, PTCA_ST_STOPPED = 1u << 1, PTCA_ST_LOADCELL_PRESENT = 1u << 2,
    PTCA_ST_LENGTH_PRESENT = 1u << 3, PTCA_ST_LDC_ERROR = 1u << 4, PTCA_ST_OVERPRESSURE = 1u << 5,
    PTCA_ST_STAGE_MOVING = 1u << 6, PTCA_ST_SETPOINT_CLAMPED = 1u << 7, PTCA_ST_TX_OVERFLOW = 1u << 8,
    PTCA_ST_HOST_SEEN = 1u << 9
};

/* Capability bits (HELLO_REPLY.capabilities). */
enum {
    PTCA_CAP_LDC = 1u << 0, PTCA_CAP_LOADCELL = 1u << 1, PTCA_CAP_LENGTH = 1u << 2,
    PTCA_CAP_STAGE = 1u << 3, PTCA_CAP_VALVE = 1u << 4, PTCA_CAP_PRESSURE_SENSOR = 1u << 5,
    PTCA_CAP_INDUCTANCE_ON_RIG = 1u << 6, PTCA_CAP_SIMULATED = 1u << 7
};

/* ERROR.code values. */
enum {
    PTCA_ERR_BAD_CRC = 1, PTCA_ERR_BAD_LENGTH = 2, PTCA_ERR_UNKNOWN_TYPE = 3, PTCA_ERR_BAD_VERSION = 4,
    PTCA_ERR_PRESSURE_CLAMPED = 5, PTCA_ERR_STAGE_OUT_OF_RANGE = 6, PTCA_ERR_REFUSED_STOPPED = 7,
    PTCA_ERR_NOT_SUPPORTED = 8, PTCA_ERR_BAD_VALUE = 9
};

/* Decoder results (negative = rejected; same order of checks as actuator/protocol.py). */
enum {
    PTCA_OK = 0, PTCA_E_COBS = -1, PTCA_E_LENGTH = -2, PTCA_E_CRC = -3, PTCA_E_VERSION = -4,
    PTCA_E_TYPE = -5, PTCA_E_OVERLONG = -6
};

typedef struct { uint32_t nonce; uint16_t sample_rate_hz; } ptca_hello_t;
typedef struct { float pressure_mpa; } ptca_set_pressure_t;
typedef struct { float length_mm; float speed_mm_s; } ptca_stage_target_t;
typedef struct { uint32_t host_time_ms; } ptca_heartbeat_t;
typedef struct {
    uint32_t nonce, boot_id;
    uint8_t protocol_version;
    char firmware_version[PTCA_STR_LEN]; /* NUL-padded, not necessarily NUL-terminated */
    char rig_id[PTCA_STR_LEN];
    uint16_t sample_rate_hz, capabilities;
    uint32_t ldc_fref_hz;
    float ldc_tank_pf, pressure_limit_mpa;
    uint16_t watchdog_ms;
} ptca_hello_reply_t;
typedef struct {
    uint32_t t_us, ldc_code;
    float inductance_uh, pressure_mpa, pressure_setpoint_mpa, force_n, length_mm;
    uint16_t status;
} ptca_sample_t;
typedef struct { uint32_t t_us; uint16_t status, rx_ok, rx_bad, tx_dropped, watchdog_trips; } ptca_rig_heartbeat_t;
typedef struct { uint8_t acked_type; uint16_t acked_seq; } ptca_ack_t;
typedef struct { uint8_t code, ref_type; uint16_t ref_seq; float detail; } ptca_error_t;

typedef struct {
    uint8_t type;
    uint16_t seq;
    union {
        ptca_hello_t hello;
        ptca_set_pressure_t set_pressure;
        ptca_stage_target_t stage_target;
        ptca_heartbeat_t heartbeat;
        ptca_hello_reply_t hello_reply;
        ptca_sample_t sample;
        ptca_rig_heartbeat_t rig_heartbeat;
        ptca_ack_t ack;
        ptca_error_t error;
    } u;
} ptca_frame_t;

/* Body size of a type in bytes, or -1 if the type is unknown. */
static inline int ptca_body_size(uint8_t type) {
    switch (type) {
    case PTCA_HELLO: return 6;
    case PTCA_SET_PRESSURE: return 4;
    case PTCA_STAGE_TARGET: return 8;
    case PTCA_STOP: return 0;
    case PTCA_HEARTBEAT: return 4;
    case PTCA_HELLO_REPLY: return 59;
    case PTCA_SAMPLE: return 30;
    case PTCA_RIG_HEARTBEAT: return 14;
    case PTCA_ACK: return 3;
    case PTCA_ERROR: return 8;
    default: return -1;
    }
}

/* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, MSB first, no xor-out.  Bitwise: no 512-byte
 * table in the Uno's 2 KB of RAM; ~40 bytes per frame costs well under 100 us at 16 MHz. */
static inline uint16_t ptca_crc16_update(uint16_t crc, const uint8_t *data, size_t len) {
    size_t i;
    int b;
    for (i = 0; i < len; i++) {
        crc ^= (uint16_t)((uint16_t)data[i] << 8);
        for (b = 0; b < 8; b++)
            crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
    }
    return crc;
}
static inline uint16_t ptca_crc16(const uint8_t *data, size_t len) {
    return ptca_crc16_update(0xFFFFu, data, len);
}

/* COBS-encode len bytes (len <= 253 keeps one block per 254 run; frames are far smaller).
 * Writes at most len + 1 + len/254 bytes, no delimiter; returns the count. */
static inline size_t ptca_cobs_encode(const uint8_t *src, size_t len, uint8_t *dst) {
    size_t code_at = 0, o = 1, i;
    uint8_t code = 1;
    for (i = 0; i < len; i++) {
        if (src[i] == 0) {
            dst[code_at] = code;
            code_at = o++;
            code = 1;
        } else {
            dst[o++] = src[i];
            if (++code == 0xFF) { /* full block: no implied zero follows */
                dst[code_at] = code;
                code_at = o++;
                code = 1;
            }
        }
    }
    dst[code_at] = code;
    return o;
}

/* COBS-decode (no delimiter in src); returns the decoded length or -1 if invalid. */
static inline int ptca_cobs_decode(const uint8_t *src, size_t len, uint8_t *dst, size_t cap) {
    size_t i = 0, o = 0, j;
    while (i < len) {
        uint8_t code = src[i];
        if (code == 0 || i + code > len) return -1;
        for (j = i + 1; j < i + code; j++) {
            if (src[j] == 0 || o >= cap) return -1;
            dst[o++] = src[j];
        }
        i += code;
        if (code != 0xFF && i < len) {
            if (o >= cap) return -1;
            dst[o++] = 0;
        }
    }
    return (int)o;
}

/* Little-endian field access, independent of the CPU's byte order. */
static inline uint8_t *ptca_put_u8(uint8_t *p, uint8_t v) { *p = v; return p + 1; }
static inline uint8_t *ptca_put_u16(uint8_t *p, uint16_t v) {
    p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); return p + 2;
}
static inline uint8_t *ptca_put_u32(uint8_t *p, uint32_t v) {
    p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); p[2] = (uint8_t)(v >> 16); p[3] = (uint8_t)(v >> 24);
    return p + 4;
}
static inline uint8_t *ptca_put_f32(uint8_t *p, float v) {
    uint32_t u;
    memcpy(&u, &v, 4);
    return ptca_put_u32(p, u);
}
static inline uint8_t *ptca_put_str(uint8_t *p, const char *s) {
    memcpy(p, s, PTCA_STR_LEN);
    return p + PTCA_STR_LEN;
}
static inline uint16_t ptca_get_u16(const uint8_t *p) { return (uint16_t)(p[0] | ((uint16_t)p[1] << 8)); }
static inline uint32_t ptca_get_u32(const uint8_t *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}
static inline float ptca_get_f32(const uint8_t *p) {
    uint32_t u = ptca_get_u32(p);
    float v;
    memcpy(&v, &u, 4);
    return v;
}

/* Pack f's body at out; returns the body length or -1 for an unknown type. */
static inline int ptca_pack_body(const ptca_frame_t *f, uint8_t *out) {
    uint8_t *p = out;
    switch (f->type) {
    case PTCA_HELLO:
        p = ptca_put_u32(p, f->u.hello.nonce); p = ptca_put_u16(p, f->u.hello.sample_rate_hz); break;
    case PTCA_SET_PRESSURE: p = ptca_put_f32(p, f->u.set_pressure.pressure_mpa); break;
    case PTCA_STAGE_TARGET:
        p = ptca_put_f32(p, f->u.stage_target.length_mm); p = ptca_put_f32(p, f->u.stage_target.speed_mm_s);
        break;
    case PTCA_STOP: break;
    case PTCA_HEARTBEAT: p = ptca_put_u32(p, f->u.heartbeat.host_time_ms); break;
    case PTCA_HELLO_REPLY: {
        const ptca_hello_reply_t *h = &f->u.hello_reply;
        p = ptca_put_u32(p, h->nonce); p = ptca_put_u32(p, h->boot_id); p = ptca_put_u8(p, h->protocol_version);
        p = ptca_put_str(p, h->firmware_version); p = ptca_put_str(p, h->rig_id);
        p = ptca_put_u16(p, h->sample_rate_hz); p = ptca_put_u16(p, h->capabilities);
        p = ptca_put_u32(p, h->ldc_fref_hz); p = ptca_put_f32(p, h->ldc_tank_pf);
        p = ptca_put_f32(p, h->pressure_limit_mpa); p = ptca_put_u16(p, h->watchdog_ms);
        break;
    }
    case PTCA_SAMPLE: {
        const ptca_sample_t *s = &f->u.sample;
        p = ptca_put_u32(p, s->t_us); p = ptca_put_u32(p, s->ldc_code); p = ptca_put_f32(p, s->inductance_uh);
        p = ptca_put_f32(p, s->pressure_mpa); p = ptca_put_f32(p, s->pressure_setpoint_mpa);
        p = ptca_put_f32(p, s->force_n); p = ptca_put_f32(p, s->length_mm); p = ptca_put_u16(p, s->status);
        break;
    }
    case PTCA_RIG_HEARTBEAT: {
        const ptca_rig_heartbeat_t *r = &f->u.rig_heartbeat;
        p = ptca_put_u32(p, r->t_us); p = ptca_put_u16(p, r->status); p = ptca_put_u16(p, r->rx_ok);
        p = ptca_put_u16(p, r->rx_bad); p = ptca_put_u16(p, r->tx_dropped); p = ptca_put_u16(p, r->watchdog_trips);
        break;
    }
    case PTCA_ACK: p = ptca_put_u8(p, f->u.ack.acked_type); p = ptca_put_u16(p, f->u.ack.acked_seq); break;
    case PTCA_ERROR:
        p = ptca_put_u8(p, f->u.error.code); p = ptca_put_u8(p, f->u.error.ref_type);
        p = ptca_put_u16(p, f->u.error.ref_seq); p = ptca_put_f32(p, f->u.error.detail);
        break;
    default: return -1;
    }
    return (int)(p - out);
}

/* Unpack a body of the right length (checked by the caller) into f->u. */
static inline void ptca_unpack_body(uint8_t type, const uint8_t *p, ptca_frame_t *f) {
    switch (type) {
    case PTCA_HELLO: f->u.hello.nonce = ptca_get_u32(p); f->u.hello.sample_rate_hz = ptca_get_u16(p + 4); break;
    case PTCA_SET_PRESSURE: f->u.set_pressure.pressure_mpa = ptca_get_f32(p); break;
    case PTCA_STAGE_TARGET:
        f->u.stage_target.length_mm = ptca_get_f32(p); f->u.stage_target.speed_mm_s = ptca_get_f32(p + 4); break;
    case PTCA_HEARTBEAT: f->u.heartbeat.host_time_ms = ptca_get_u32(p); break;
    case PTCA_HELLO_REPLY: {
        ptca_hello_reply_t *h = &f->u.hello_reply;
        h->nonce = ptca_get_u32(p); h->boot_id = ptca_get_u32(p + 4); h->protocol_version = p[8];
        memcpy(h->firmware_version, p + 9, PTCA_STR_LEN); memcpy(h->rig_id, p + 25, PTCA_STR_LEN);
        h->sample_rate_hz = ptca_get_u16(p + 41); h->capabilities = ptca_get_u16(p + 43);
        h->ldc_fref_hz = ptca_get_u32(p + 45); h->ldc_tank_pf = ptca_get_f32(p + 49);
        h->pressure_limit_mpa = ptca_get_f32(p + 53); h->watchdog_ms = ptca_get_u16(p + 57);
        break;
    }
    case PTCA_SAMPLE: {
        ptca_sample_t *s = &f->u.sample;
        s->t_us = ptca_get_u32(p); s->ldc_code = ptca_get_u32(p + 4); s->inductance_uh = ptca_get_f32(p + 8);
        s->pressure_mpa = ptca_get_f32(p + 12); s->pressure_setpoint_mpa = ptca_get_f32(p + 16);
        s->force_n = ptca_get_f32(p + 20); s->length_mm = ptca_get_f32(p + 24); s->status = ptca_get_u16(p + 28);
        break;
    }
    case PTCA_RIG_HEARTBEAT: {
        ptca_rig_heartbeat_t *r = &f->u.rig_heartbeat;
        r->t_us = ptca_get_u32(p); r->status = ptca_get_u16(p + 4); r->rx_ok = ptca_get_u16(p + 6);
        r->rx_bad = ptca_get_u16(p + 8); r->tx_dropped = ptca_get_u16(p + 10); r->watchdog_trips = ptca_get_u16(p + 12);
        break;
    }
    case PTCA_ACK: f->u.ack.acked_type = p[0]; f->u.ack.acked_seq = ptca_get_u16(p + 1); break;
    case PTCA_ERROR:
        f->u.error.code = p[0]; f->u.error.ref_type = p[1]; f->u.error.ref_seq = ptca_get_u16(p + 2);
        f->u.error.detail = ptca_get_f32(p + 4);
        break;
    default: break; /* STOP has no body */
    }
}

/* Encode f into out (>= PTCA_MAX_WIRE bytes) including the trailing 0x00; returns the length,
 * or 0 for an unknown type. */
static inline size_t ptca_encode(const ptca_frame_t *f, uint8_t *out) {
    uint8_t payload[PTCA_MAX_PAYLOAD];
    uint16_t crc;
    size_t n;
    int body = ptca_pack_body(f, payload + PTCA_HEADER_SIZE);
    if (body < 0) return 0;
    payload[0] = PTCA_PROTOCOL_VERSION;
    payload[1] = f->type;
    ptca_put_u16(payload + 2, f->seq);
    crc = ptca_crc16(payload, PTCA_HEADER_SIZE + (size_t)body);
    ptca_put_u16(payload + PTCA_HEADER_SIZE + body, crc);
    n = ptca_cobs_encode(payload, PTCA_HEADER_SIZE + (size_t)body + PTCA_CRC_SIZE, out);
    out[n] = 0;
    return n + 1;
}

/* Decode one COBS chunk (no delimiter) into f; returns PTCA_OK or a PTCA_E_* code. */
static inline int ptca_decode(const uint8_t *enc, size_t len, ptca_frame_t *f) {
    uint8_t payload[PTCA_MAX_PAYLOAD];
    int n, body;
    if (len > PTCA_MAX_ENCODED) return PTCA_E_OVERLONG;
    n = ptca_cobs_decode(enc, len, payload, sizeof payload);
    if (n < 0) return PTCA_E_COBS;
    if (n < PTCA_HEADER_SIZE + PTCA_CRC_SIZE) return PTCA_E_LENGTH;
    if (ptca_crc16(payload, (size_t)n - PTCA_CRC_SIZE) != ptca_get_u16(payload + n - PTCA_CRC_SIZE))
        return PTCA_E_CRC;
    if (payload[0] != PTCA_PROTOCOL_VERSION) return PTCA_E_VERSION;
    body = ptca_body_size(payload[1]);
    if (body < 0) return PTCA_E_TYPE;
    if (n != PTCA_HEADER_SIZE + body + PTCA_CRC_SIZE) return PTCA_E_LENGTH;
    f->type = payload[1];
    f->seq = ptca_get_u16(payload + 2);
    ptca_unpack_body(f->type, payload + PTCA_HEADER_SIZE, f);
    return PTCA_OK;
}

/* Byte-at-a-time receiver for a UART. */
typedef struct {
    uint8_t buf[PTCA_MAX_ENCODED];
    uint8_t len;
    uint8_t overflow; /* more than PTCA_MAX_ENCODED bytes without a delimiter: drop until 0x00 */
} ptca_rx_t;

static inline void ptca_rx_init(ptca_rx_t *rx) { rx->len = 0; rx->overflow = 0; }

/* Feed one byte: returns 1 if f now holds a frame, 0 if nothing yet (or an empty chunk),
 * or a PTCA_E_* code for a rejected chunk. */
static inline int ptca_rx_byte(ptca_rx_t *rx, uint8_t b, ptca_frame_t *f) {
    int r;
    if (b != 0) {
        if (rx->len < PTCA_MAX_ENCODED) rx->buf[rx->len++] = b;
        else rx->overflow = 1;
        return 0;
    }
    if (rx->overflow) r = PTCA_E_OVERLONG;
    else if (rx->len == 0) r = 0;
    else {
        r = ptca_decode(rx->buf, rx->len, f);
        if (r == PTCA_OK) r = 1;
    }
    rx->len = 0;
    rx->overflow = 0;
    return r;
}

#ifdef __cplusplus
}
#endif
#endif /* PTCA_FRAME_H */
