/*
 * ptca_codec - native build of firmware/ptca_rig/ptca_frame.h, driven line by line on stdin so
 * tests/test_firmware.py can compare it with actuator/protocol.py byte for byte.
 *
 *   ptca_codec encode   line: TYPE SEQ V1 V2 ...   ->  hex of the wire frame (with the 00)
 *   ptca_codec decode   line: hex of a wire chunk  ->  TYPE SEQ V1 V2 ...  or  ERR <code>
 *   ptca_codec rx       line: hex of a byte stream ->  one decoded line / ERR per chunk (ptca_rx_byte)
 *
 * TYPE and SEQ are decimal; every field value is hex: integers as numbers, floats as their 32-bit
 * pattern (so NaN payloads survive), strings as hex bytes without trailing NULs ("-" if empty).
 */
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../ptca_rig/ptca_frame.h"

enum kind { U8, U16, U32, F32, STR };
typedef struct { enum kind kind; size_t off; } field_t;
typedef struct { uint8_t type; int n; field_t f[12]; } layout_t;

#define O(m) offsetof(ptca_frame_t, u.m)
static const layout_t LAYOUTS[] = {
    {PTCA_HELLO, 2, {{U32, O(hello.nonce)}, {U16, O(hello.sample_rate_hz)}}},
    {PTCA_SET_PRESSURE, 1, {{F32, O(set_pressure.pressure_mpa)}}},
    {PTCA_STAGE_TARGET, 2, {{F32, O(stage_target.length_mm)}, {F32, O(stage_target.speed_mm_s)}}},
    {PTCA_STOP, 0, {{U8, 0}}},
    {PTCA_HEARTBEAT, 1, {{U32, O(heartbeat.host_time_ms)}}},
    {PTCA_HELLO_REPLY, 11, {{U32, O(hello_reply.nonce)}, {U32, O(hello_reply.boot_id)},
        {U8, O(hello_reply.protocol_version)}, {STR, O(hello_reply.firmware_version)},
        {STR, O(hello_reply.rig_id)}, {U16, O(hello_reply.sample_rate_hz)},
        {U16, O(hello_reply.capabilities)}, {U32, O(hello_reply.ldc_fref_hz)},
        {F32, O(hello_reply.ldc_tank_pf)}, {F32, O(hello_reply.pressure_limit_mpa)},
        {U16, O(hello_reply.watchdog_ms)}}},
    {PTCA_SAMPLE, 8, {{U32, O(sample.t_us)}, {U32, O(sample.ldc_code)}, {F32, O(sample.inductance_uh)},
        {F32, O(sample.pressure_mpa)}, {F32, O(sample.pressure_setpoint_mpa)}, {F32, O(sample.force_n)},
        {F32, O(sample.length_mm)}, {U16, O(sample.status)}}},
    {PTCA_RIG_HEARTBEAT, 6, {{U32, O(rig_heartbeat.t_us)}, {U16, O(rig_heartbeat.status)},
        {U16, O(rig_heartbeat.rx_ok)}, {U16, O(rig_heartbeat.rx_bad)}, {U16, O(rig_heartbeat.tx_dropped)},
        {U16, O(rig_heartbeat.watchdog_trips)}}},
    {PTCA_ACK, 2, {{U8, O(ack.acked_type)}, {U16, O(ack.acked_seq)}}},
    {PTCA_ERROR, 4, {{U8, O(error.code)}, {U8, O(error.ref_type)}, {U16, O(error.ref_seq)},
        {F32, O(error.detail)}}},
};

static const layout_t *find(uint8_t type) {
    size_t i;
    for (i = 0; i < sizeof LAYOUTS / sizeof LAYOUTS[0]; i++)
        if (LAYOUTS[i].type == type) return &LAYOUTS[i];
    return NULL;
}

static int unhex(const char *s, uint8_t *out, size_t cap) {
    size_t n = strlen(s), i;
    unsigned v;
    if (n % 2 || n / 2 > cap) return -1;
    for (i = 0; i < n / 2; i++) {
        if (sscanf(s + 2 * i, "%2x", &v) != 1) return -1;
        out[i] = (uint8_t)v;
    }
    return (int)(n / 2);
}

static int do_encode(char *line) {
    ptca_frame_t f;
    uint8_t wire[PTCA_MAX_WIRE];
    const layout_t *lay;
    char *tok = strtok(line, " \n");
    int i;
    size_t n;
    memset(&f, 0, sizeof f);
    if (!tok) return 0;
    f.type = (uint8_t)strtoul(tok, NULL, 10);
    tok = strtok(NULL, " \n");
    f.seq = (uint16_t)strtoul(tok ? tok : "0", NULL, 10);
    lay = find(f.type);
    if (!lay) { puts("ERR type"); return 0; }
    for (i = 0; i < lay->n; i++) {
        char *base = (char *)&f + lay->f[i].off;
        unsigned long v;
        tok = strtok(NULL, " \n");
        if (!tok) { puts("ERR fields"); return 0; }
        if (lay->f[i].kind == STR) {
            memset(base, 0, PTCA_STR_LEN);
            if (strcmp(tok, "-") != 0 && unhex(tok, (uint8_t *)base, PTCA_STR_LEN) < 0) {
                puts("ERR str"); return 0;
            }
            continue;
        }
        v = strtoul(tok, NULL, 16);
        switch (lay->f[i].kind) {
        case U8: { uint8_t x = (uint8_t)v; memcpy(base, &x, 1); break; }
        case U16: { uint16_t x = (uint16_t)v; memcpy(base, &x, 2); break; }
        default: { uint32_t x = (uint32_t)v; memcpy(base, &x, 4); break; } /* U32 and F32 bits */
        }
    }
    n = ptca_encode(&f, wire);
    for (i = 0; i < (int)n; i++) printf("%02x", wire[i]);
    putchar('\n');
    return 0;
}

static void print_frame(const ptca_frame_t *f) {
    const layout_t *lay = find(f->type);
    int i, k;
    printf("%u %u", f->type, f->seq);
    for (i = 0; lay && i < lay->n; i++) {
        const char *base = (const char *)f + lay->f[i].off;
        switch (lay->f[i].kind) {
        case U8: printf(" %x", (unsigned)*(const uint8_t *)base); break;
        case U16: { uint16_t x; memcpy(&x, base, 2); printf(" %x", (unsigned)x); break; }
        case U32:
        case F32: { uint32_t x; memcpy(&x, base, 4); printf(" %lx", (unsigned long)x); break; }
        case STR:
            for (k = PTCA_STR_LEN; k > 0 && base[k - 1] == 0; k--) {}
            putchar(' ');
            if (k == 0) putchar('-');
            while (k-- > 0) printf("%02x", (unsigned)(uint8_t)*base++);
            break;
        }
    }
    putchar('\n');
}

static void do_decode(char *line) {
    uint8_t buf[1024];
    ptca_frame_t f;
    int n, r;
    line[strcspn(line, " \n")] = 0;
    n = unhex(line, buf, sizeof buf);
    if (n < 0) { puts("ERR hex"); return; }
    if (n > 0 && buf[n - 1] == 0) n--; /* the delimiter */
    r = ptca_decode(buf, (size_t)n, &f);
    if (r != PTCA_OK) printf("ERR %d\n", r);
    else print_frame(&f);
}

static void do_rx(char *line) {
    static uint8_t buf[65536];
    ptca_rx_t rx;
    ptca_frame_t f;
    int n, i, r;
    line[strcspn(line, " \n")] = 0;
    n = unhex(line, buf, sizeof buf);
    if (n < 0) { puts("ERR hex"); return; }
    ptca_rx_init(&rx);
    for (i = 0; i < n; i++) {
        r = ptca_rx_byte(&rx, buf[i], &f);
        if (r == 1) print_frame(&f);
        else if (r < 0) printf("ERR %d\n", r);
    }
    puts("END");
}

int main(int argc, char **argv) {
    static char line[140000];
    if (argc != 2 || (strcmp(argv[1], "encode") && strcmp(argv[1], "decode") && strcmp(argv[1], "rx"))) {
        fprintf(stderr, "usage: %s encode|decode|rx < lines\n", argv[0]);
        return 2;
    }
    while (fgets(line, sizeof line, stdin)) {
        if (argv[1][0] == 'e') do_encode(line);
        else if (argv[1][0] == 'd') do_decode(line);
        else do_rx(line);
        fflush(stdout);
    }
    return 0;
}
