/*
 * ptca_rig - firmware for one FR-PTCA test rig (paper Sec. III-A): LDC1614 inductance chip and
 * MCP4725 DAC on I2C, HX711 load-cell amplifier (bit-banged), SMC ITV1050 proportional valve
 * (analogue setpoint from the DAC, analogue pressure monitor on A0), stepper + linear stage
 * (STEP/DIR from a Timer1 interrupt).  Speaks the ptca rig protocol v1 (docs/protocol.md) over
 * the USB serial port at 500 kBd.
 *
 * Safety rules this file keeps:
 *  - the valve is commanded to 0 MPa first thing at boot (the DAC keeps its value across an MCU
 *    reset, and its EEPROM power-on value is forced to 0 once);
 *  - no valid host frame for PTCA_WATCHDOG_MS (250 ms) -> vent to 0 MPa, flag WATCHDOG_TRIPPED;
 *  - STOP vents and halts the stage, latched until the next HELLO;
 *  - measured pressure above the limit -> vent, flag OVERPRESSURE;
 *  - the AVR hardware watchdog resets the MCU if the loop hangs (e.g. a stuck I2C bus).
 * Wiring and calibration: firmware/README.md.
 */
#include <Arduino.h>
#include <EEPROM.h>
#include <Wire.h>
#include <avr/wdt.h>
#include <math.h>

#include "ptca_frame.h"

/* ---- configuration (edit for your rig) --------------------------------------------------------- */
#define FIRMWARE_VERSION "ptca-rig 1.0.0"
#define RIG_ID "rig-0"
#define BAUD 500000UL
#define SAMPLE_RATE_DEFAULT_HZ 200
#define SAMPLE_RATE_MIN_HZ 10
#define SAMPLE_RATE_MAX_HZ 500           /* LDC RCOUNT below is sized for this */
#define PRESSURE_LIMIT_MPA 0.70f         /* paper's range is 0..0.66 MPa */
#define VALVE_FULL_SCALE_MPA 0.90f       /* ITV1050: 0.9 MPa at full-scale command */
#define DAC_FULL_SCALE 4095              /* MCP4725 12 bit at VDD = 5 V = valve full-scale input */
#define PRESSURE_MONITOR_PIN A0          /* ITV1050 monitor output, 1..5 V = 0..full scale */
#define LDC_ADDR 0x2A                    /* LDC1614 with ADDR low */
#define LDC_FREF_HZ 40000000UL           /* external 40 MHz oscillator on CLKIN */
#define LDC_TANK_PF 330.0f               /* parallel tank capacitor on channel 0 */
#define LDC_SD_PIN 8                     /* shutdown: LOW = active */
#define DAC_ADDR 0x60                    /* MCP4725 A0 low (Adafruit boards: 0x62) */
#define HX711_DOUT_PIN 4
#define HX711_SCK_PIN 5
#define HX711_OFFSET 0L                  /* raw counts at zero force (calibrate) */
#define HX711_COUNTS_PER_N 10000.0f      /* raw counts per newton (calibrate) */
#define STEP_PIN 3
#define DIR_PIN 6
#define STEPPER_ENABLE_PIN 7             /* LOW = driver enabled */
#define STEPS_PER_MM 400.0f              /* 200 steps x 16 microsteps / 8 mm lead */
#define LENGTH_AT_BOOT_MM 100.0f         /* stage must be at this length at power-up (no homing) */
#define LENGTH_MIN_MM 40.0f
#define LENGTH_MAX_MM 300.0f
#define STAGE_SPEED_MAX_MM_S 10.0f
#define STEP_TICK_HZ 10000UL             /* Timer1 tick; one step needs 2 ticks -> 5 kHz max */

/* ---- LDC1614 registers (datasheet SNOSCY9) ------------------------------------------------------ */
#define LDC_DATA0_MSB 0x00
#define LDC_DATA0_LSB 0x01
#define LDC_RCOUNT0 0x08
#define LDC_SETTLECOUNT0 0x10
#define LDC_CLOCK_DIVIDERS0 0x14
#define LDC_ERROR_CONFIG 0x19
#define LDC_CONFIG 0x1A
#define LDC_MUX_CONFIG 0x1B
#define LDC_RESET_DEV 0x1C
#define LDC_DRIVE_CURRENT0 0x1E
#define LDC_DEVICE_ID 0x7F

static uint16_t sample_rate_hz = SAMPLE_RATE_DEFAULT_HZ;
static uint32_t sample_period_us = 1000000UL / SAMPLE_RATE_DEFAULT_HZ;
static uint32_t next_sample_us;
static uint32_t last_host_ms;
static uint32_t last_rig_hb_ms;
static uint32_t boot_id;
static uint16_t status = 0;
static uint16_t tx_seq = 0;
static uint16_t rx_ok = 0, rx_bad = 0, tx_dropped = 0, watchdog_trips = 0;
static uint16_t capabilities = PTCA_CAP_VALVE | PTCA_CAP_STAGE | PTCA_CAP_LENGTH | PTCA_CAP_INDUCTANCE_ON_RIG;
static float setpoint_mpa = 0.0f;
static float force_n = NAN;
static bool ldc_ok = false;
static ptca_rx_t rx;

/* Stage state shared with the Timer1 ISR. */
static volatile int32_t stage_pos_steps = 0;
static volatile int32_t stage_target_steps = 0;
static volatile uint16_t stage_rate_sps = 0;   /* steps per second */
static volatile uint16_t stage_acc = 0;
static volatile uint8_t step_high = 0;

static uint16_t sat_inc(uint16_t v) { return v == 0xFFFF ? v : (uint16_t)(v + 1); }

/* ---- outputs: serial frames ------------------------------------------------------------------- */
static void send_frame(ptca_frame_t *f, bool droppable) {
    uint8_t wire[PTCA_MAX_WIRE];
    f->seq = tx_seq++;  /* also for a dropped frame: the host then sees the loss as a seq gap */
    size_t n = ptca_encode(f, wire);
    if (droppable && Serial.availableForWrite() < (int)n) {
        /* Never block the sample loop on a busy UART. */
        tx_dropped = sat_inc(tx_dropped);
        status |= PTCA_ST_TX_OVERFLOW;
        return;
    }
    Serial.write(wire, n);
}

static void send_ack(uint8_t type, uint16_t seq) {
    ptca_frame_t f;
    f.type = PTCA_ACK;
    f.u.ack.acked_type = type;
    f.u.ack.acked_seq = seq;
    send_frame(&f, false);
}

static void send_error(uint8_t code, uint8_t ref_type, uint16_t ref_seq, float detail) {
    ptca_frame_t f;
    f.type = PTCA_ERROR;
    f.u.error.code = code;
    f.u.error.ref_type = ref_type;
    f.u.error.ref_seq = ref_seq;
    f.u.error.detail = detail;
    send_frame(&f, false);
}

/* ---- valve: MCP4725 DAC ------------------------------------------------------------------------ */
static void dac_write(uint16_t code) {
    Wire.beginTransmission(DAC_ADDR);
    Wire.write((uint8_t)((code >> 8) & 0x0F)); /* fast mode, power-down bits 00 */
    Wire.write((uint8_t)(code & 0xFF));
    Wire.endTransmission();
}

static void valve_set(float mpa) {
    setpoint_mpa = mpa;
    float x = mpa / VALVE_FULL_SCALE_MPA * DAC_FULL_SCALE + 0.5f;
    dac_write(x <= 0 ? 0 : x >= DAC_FULL_SCALE ? DAC_FULL_SCALE : (uint16_t)x);
}

/* The DAC powers up at its EEPROM value: make sure that is 0 MPa (written only if it is not,
 * so the EEPROM is not worn by every boot). */
static void dac_force_eeprom_zero(void) {
    if (Wire.requestFrom((uint8_t)DAC_ADDR, (uint8_t)5) != 5) return;
    uint8_t b[5];
    for (uint8_t i = 0; i < 5; i++) b[i] = Wire.read();
    uint16_t eeprom = ((uint16_t)(b[3] & 0x0F) << 8) | b[4];
    if (eeprom == 0 && (b[3] & 0x60) == 0) return;
    Wire.beginTransmission(DAC_ADDR);
    Wire.write(0x60); /* write DAC register and EEPROM */
    Wire.write(0);
    Wire.write(0);
    Wire.endTransmission();
}

static void vent(void) { valve_set(0.0f); }

static float pressure_measured_mpa(void) {
    float v = analogRead(PRESSURE_MONITOR_PIN) * (5.0f / 1023.0f);
    if (v < 0.5f) return NAN; /* monitor output below its 1 V floor: not wired */
    return (v - 1.0f) * (VALVE_FULL_SCALE_MPA / 4.0f);
}

/* ---- LDC1614 ---------------------------------------------------------------------------------- */
static bool ldc_write(uint8_t reg, uint16_t v) {
    Wire.beginTransmission(LDC_ADDR);
    Wire.write(reg);
    Wire.write((uint8_t)(v >> 8));
    Wire.write((uint8_t)v);
    return Wire.endTransmission() == 0;
}

static bool ldc_read(uint8_t reg, uint16_t *v) {
    Wire.beginTransmission(LDC_ADDR);
    Wire.write(reg);
    if (Wire.endTransmission(false) != 0) return false;
    if (Wire.requestFrom((uint8_t)LDC_ADDR, (uint8_t)2) != 2) return false;
    *v = (uint16_t)Wire.read() << 8;
    *v |= Wire.read();
    return true;
}

static bool ldc_setup(void) {
    uint16_t id;
    digitalWrite(LDC_SD_PIN, LOW);
    delay(2);
    if (!ldc_read(LDC_DEVICE_ID, &id) || id != 0x3055) return false;
    ldc_write(LDC_RESET_DEV, 0x8000);
    delay(2);
    /* Conversion time = RCOUNT*16/fref: 0x0800 -> 0.82 ms, fits the 2 ms period at 500 Hz. */
    ldc_write(LDC_RCOUNT0, 0x0800);
    ldc_write(LDC_SETTLECOUNT0, 0x000A);
    /* FIN_SEL = 1 (differential sensor below 8.75 MHz), FREF_DIVIDER = 1: so the host's
     * f = code * fref / 2^28 holds with fref = LDC_FREF_HZ. */
    ldc_write(LDC_CLOCK_DIVIDERS0, 0x1001);
    ldc_write(LDC_ERROR_CONFIG, 0x0000);
    ldc_write(LDC_DRIVE_CURRENT0, 0x9000); /* tune so the tank amplitude is 1.2-1.8 V */
    ldc_write(LDC_MUX_CONFIG, 0x020C);     /* continuous ch0, deglitch 10 MHz */
    /* Active ch0, sleep off, RP override, auto-amplitude off, external clock: starts converting. */
    ldc_write(LDC_CONFIG, 0x1601);
    return true;
}

/* Reads DATA0 (MSB first: reading MSB latches LSB).  Returns the 28-bit code, 0 on failure. */
static uint32_t ldc_sample(bool *error) {
    uint16_t msb, lsb;
    if (!ldc_ok || !ldc_read(LDC_DATA0_MSB, &msb) || !ldc_read(LDC_DATA0_LSB, &lsb)) {
        *error = true;
        return 0;
    }
    *error = (msb & 0xF000) != 0; /* ERR_UR0/OR0/WD0/AE0 */
    return ((uint32_t)(msb & 0x0FFF) << 16) | lsb;
}

/* ---- HX711 (channel A, gain 128) -------------------------------------------------------------- */
static bool hx711_ready(void) { return digitalRead(HX711_DOUT_PIN) == LOW; }

static int32_t hx711_read(void) {
    uint32_t v = 0;
    noInterrupts(); /* SCK high > 60 us powers the chip down: keep pulses short */
    for (uint8_t i = 0; i < 24; i++) {
        digitalWrite(HX711_SCK_PIN, HIGH);
        delayMicroseconds(1);
        v = (v << 1) | (uint32_t)digitalRead(HX711_DOUT_PIN);
        digitalWrite(HX711_SCK_PIN, LOW);
        delayMicroseconds(1);
    }
    digitalWrite(HX711_SCK_PIN, HIGH); /* 25th pulse: next conversion channel A, gain 128 */
    delayMicroseconds(1);
    digitalWrite(HX711_SCK_PIN, LOW);
    interrupts();
    if (v & 0x800000UL) v |= 0xFF000000UL; /* sign-extend 24 bit */
    return (int32_t)v;
}

/* ---- stage: Timer1 at STEP_TICK_HZ, rate accumulator ------------------------------------------- */
ISR(TIMER1_COMPA_vect) {
    if (step_high) {
        digitalWrite(STEP_PIN, LOW);
        step_high = 0;
        return;
    }
    int32_t d = stage_target_steps - stage_pos_steps;
    if (d == 0 || stage_rate_sps == 0) return;
    stage_acc += stage_rate_sps;
    if (stage_acc < STEP_TICK_HZ / 2) return; /* a step takes two ticks (high, low) */
    stage_acc -= STEP_TICK_HZ / 2;
    digitalWrite(DIR_PIN, d > 0 ? HIGH : LOW);
    digitalWrite(STEP_PIN, HIGH);
    step_high = 1;
    stage_pos_steps += d > 0 ? 1 : -1;
}

static void stage_setup(void) {
    pinMode(STEP_PIN, OUTPUT);
    pinMode(DIR_PIN, OUTPUT);
    pinMode(STEPPER_ENABLE_PIN, OUTPUT);
    digitalWrite(STEPPER_ENABLE_PIN, LOW);
    noInterrupts();
    TCCR1A = 0;
    TCCR1B = _BV(WGM12) | _BV(CS11);                 /* CTC, prescaler 8 -> 2 MHz */
    OCR1A = (uint16_t)(F_CPU / 8 / STEP_TICK_HZ - 1);
    TIMSK1 = _BV(OCIE1A);
    interrupts();
}

static float stage_length_mm(bool *moving) {
    noInterrupts();
    int32_t pos = stage_pos_steps, tgt = stage_target_steps;
    interrupts();
    *moving = pos != tgt;
    return LENGTH_AT_BOOT_MM + pos / STEPS_PER_MM;
}

static void stage_halt(void) {
    noInterrupts();
    stage_target_steps = stage_pos_steps;
    interrupts();
}

/* ---- command handling ------------------------------------------------------------------------- */
static void send_hello_reply(uint32_t nonce) {
    ptca_frame_t f;
    memset(&f, 0, sizeof f);
    f.type = PTCA_HELLO_REPLY;
    ptca_hello_reply_t *h = &f.u.hello_reply;
    h->nonce = nonce;
    h->boot_id = boot_id;
    h->protocol_version = PTCA_PROTOCOL_VERSION;
    strncpy(h->firmware_version, FIRMWARE_VERSION, PTCA_STR_LEN);
    strncpy(h->rig_id, RIG_ID, PTCA_STR_LEN);
    h->sample_rate_hz = sample_rate_hz;
    h->capabilities = capabilities;
    h->ldc_fref_hz = LDC_FREF_HZ;
    h->ldc_tank_pf = LDC_TANK_PF;
    h->pressure_limit_mpa = PRESSURE_LIMIT_MPA;
    h->watchdog_ms = PTCA_WATCHDOG_MS;
    send_frame(&f, false);
}

static void handle(const ptca_frame_t *f) {
    switch (f->type) {
    case PTCA_HELLO: {
        uint16_t r = f->u.hello.sample_rate_hz;
        if (r) {
            sample_rate_hz = r < SAMPLE_RATE_MIN_HZ ? SAMPLE_RATE_MIN_HZ : r > SAMPLE_RATE_MAX_HZ ? SAMPLE_RATE_MAX_HZ : r;
            sample_period_us = 1000000UL / sample_rate_hz;
        }
        status = (status | PTCA_ST_HOST_SEEN) & ~PTCA_ST_STOPPED; /* a new session starts unstopped */
        send_hello_reply(f->u.hello.nonce);
        break;
    }
    case PTCA_SET_PRESSURE: {
        float v = f->u.set_pressure.pressure_mpa;
        if (status & PTCA_ST_STOPPED) { send_error(PTCA_ERR_REFUSED_STOPPED, f->type, f->seq, v); break; }
        if (isnan(v) || isinf(v)) { send_error(PTCA_ERR_BAD_VALUE, f->type, f->seq, v); break; }
        status &= ~(PTCA_ST_WATCHDOG_TRIPPED | PTCA_ST_SETPOINT_CLAMPED);
        if (v < 0.0f || v > PRESSURE_LIMIT_MPA) {
            valve_set(v < 0.0f ? 0.0f : PRESSURE_LIMIT_MPA);
            status |= PTCA_ST_SETPOINT_CLAMPED;
            send_error(PTCA_ERR_PRESSURE_CLAMPED, f->type, f->seq, v);
        } else {
            valve_set(v);
            send_ack(f->type, f->seq);
        }
        break;
    }
    case PTCA_STAGE_TARGET: {
        float x = f->u.stage_target.length_mm, s = f->u.stage_target.speed_mm_s;
        if (status & PTCA_ST_STOPPED) { send_error(PTCA_ERR_REFUSED_STOPPED, f->type, f->seq, x); break; }
        if (isnan(x) || isinf(x) || isnan(s) || !(s > 0.0f)) { send_error(PTCA_ERR_BAD_VALUE, f->type, f->seq, s); break; }
        bool clamped = x < LENGTH_MIN_MM || x > LENGTH_MAX_MM;
        float xc = x < LENGTH_MIN_MM ? LENGTH_MIN_MM : x > LENGTH_MAX_MM ? LENGTH_MAX_MM : x;
        float sc = s > STAGE_SPEED_MAX_MM_S ? STAGE_SPEED_MAX_MM_S : s;
        noInterrupts();
        stage_target_steps = (int32_t)lroundf((xc - LENGTH_AT_BOOT_MM) * STEPS_PER_MM);
        stage_rate_sps = (uint16_t)(sc * STEPS_PER_MM);
        interrupts();
        if (clamped) send_error(PTCA_ERR_STAGE_OUT_OF_RANGE, f->type, f->seq, x);
        else send_ack(f->type, f->seq);
        break;
    }
    case PTCA_STOP:
        vent();
        stage_halt();
        status |= PTCA_ST_STOPPED;
        send_ack(f->type, f->seq);
        break;
    case PTCA_HEARTBEAT:
    default:
        break;
    }
}

static void poll_serial(void) {
    ptca_frame_t f;
    int n = Serial.available();
    while (n-- > 0) {
        int r = ptca_rx_byte(&rx, (uint8_t)Serial.read(), &f);
        if (r == 1) {
            rx_ok = sat_inc(rx_ok);
            last_host_ms = millis(); /* any valid host frame feeds the watchdog */
            handle(&f);
        } else if (r < 0) {
            rx_bad = sat_inc(rx_bad);
            if (r == PTCA_E_CRC) send_error(PTCA_ERR_BAD_CRC, 0, 0, NAN);
            else if (r == PTCA_E_VERSION) send_error(PTCA_ERR_BAD_VERSION, 0, 0, PTCA_PROTOCOL_VERSION);
            else if (r == PTCA_E_TYPE) send_error(PTCA_ERR_UNKNOWN_TYPE, 0, 0, NAN);
            else if (r == PTCA_E_LENGTH) send_error(PTCA_ERR_BAD_LENGTH, 0, 0, NAN);
        }
    }
}

/* ---- sampling ------------------------------------------------------------------------------ */
static void take_sample(uint32_t t_us) {
    ptca_frame_t f;
    ptca_sample_t *s = &f.u.sample;
    bool ldc_err = false, moving = false;
    f.type = PTCA_SAMPLE;
    s->t_us = t_us;
    s->ldc_code = ldc_sample(&ldc_err);
    if (ldc_err) status |= PTCA_ST_LDC_ERROR;
    else status &= ~PTCA_ST_LDC_ERROR;
    if (s->ldc_code) {
        float fs = s->ldc_code * ((float)LDC_FREF_HZ / 268435456.0f);
        float w = 2.0f * (float)M_PI * fs;
        s->inductance_uh = 1e6f / (w * w * LDC_TANK_PF * 1e-12f);
    } else {
        s->inductance_uh = NAN;
    }
    s->pressure_mpa = pressure_measured_mpa();
    if (s->pressure_mpa > PRESSURE_LIMIT_MPA + 0.05f) {
        vent();
        status |= PTCA_ST_OVERPRESSURE;
    }
    if (hx711_ready()) {
        force_n = (hx711_read() - HX711_OFFSET) / HX711_COUNTS_PER_N;
        status |= PTCA_ST_LOADCELL_PRESENT;
        capabilities |= PTCA_CAP_LOADCELL;
    }
    s->force_n = (status & PTCA_ST_LOADCELL_PRESENT) ? force_n : NAN;
    s->length_mm = stage_length_mm(&moving);
    status |= PTCA_ST_LENGTH_PRESENT;
    if (moving) status |= PTCA_ST_STAGE_MOVING;
    else status &= ~PTCA_ST_STAGE_MOVING;
    s->pressure_setpoint_mpa = setpoint_mpa;
    s->status = status;
    status &= ~PTCA_ST_TX_OVERFLOW; /* reported once; set again by the next drop */
    send_frame(&f, true);
}

static void send_rig_heartbeat(uint32_t t_us) {
    ptca_frame_t f;
    f.type = PTCA_RIG_HEARTBEAT;
    f.u.rig_heartbeat.t_us = t_us;
    f.u.rig_heartbeat.status = status;
    f.u.rig_heartbeat.rx_ok = rx_ok;
    f.u.rig_heartbeat.rx_bad = rx_bad;
    f.u.rig_heartbeat.tx_dropped = tx_dropped;
    f.u.rig_heartbeat.watchdog_trips = watchdog_trips;
    send_frame(&f, true);
}

/* Random per boot: an EEPROM boot counter (guarantees a change) mixed with ADC noise. */
static uint32_t make_boot_id(void) {
    uint32_t count;
    EEPROM.get(0, count);
    count++;
    EEPROM.put(0, count);
    uint32_t h = 2166136261UL ^ count;
    for (uint8_t i = 0; i < 32; i++) {
        h = (h ^ (uint32_t)(analogRead(A3) ^ micros())) * 16777619UL;
    }
    return h;
}

void setup(void) {
    wdt_disable();
    Wire.begin();
    Wire.setClock(400000);
    Wire.setWireTimeout(3000, true); /* a stuck bus must not hang the watchdog logic */
    vent();                          /* before anything else: the DAC survived our reset */
    dac_force_eeprom_zero();
    pinMode(LDC_SD_PIN, OUTPUT);
    pinMode(HX711_DOUT_PIN, INPUT);
    pinMode(HX711_SCK_PIN, OUTPUT);
    digitalWrite(HX711_SCK_PIN, LOW);
    ldc_ok = ldc_setup();
    if (ldc_ok) capabilities |= PTCA_CAP_LDC;
    if (pressure_measured_mpa() == pressure_measured_mpa()) capabilities |= PTCA_CAP_PRESSURE_SENSOR;
    stage_setup();
    boot_id = make_boot_id();
    ptca_rx_init(&rx);
    Serial.begin(BAUD);
    last_host_ms = millis();
    next_sample_us = micros();
    wdt_enable(WDTO_500MS);
}

void loop(void) {
    wdt_reset();
    poll_serial();
    uint32_t now_ms = millis();
    if ((status & PTCA_ST_HOST_SEEN) && !(status & PTCA_ST_WATCHDOG_TRIPPED) &&
        now_ms - last_host_ms > PTCA_WATCHDOG_MS) {
        vent();
        status |= PTCA_ST_WATCHDOG_TRIPPED;
        watchdog_trips = sat_inc(watchdog_trips);
    }
    uint32_t now_us = micros();
    if ((int32_t)(now_us - next_sample_us) >= 0) {
        next_sample_us += sample_period_us;
        if ((int32_t)(now_us - next_sample_us) > (int32_t)sample_period_us) next_sample_us = now_us; /* fell behind */
        take_sample(now_us);
    }
    if (now_ms - last_rig_hb_ms >= 1000) {
        last_rig_hb_ms = now_ms;
        send_rig_heartbeat(now_us);
    }
}
