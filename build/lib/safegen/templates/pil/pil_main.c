/* pil_main.c -- the PIL firmware's protocol loop (docs/pil.md), portable: its only hardware dependency is
 * pil_port.h.  Frames are those of sg_pil_protocol.h; one request at a time, each answered by its reply or
 * by an ERROR frame (bad CRC, wrong sequence number, wrong length, unknown type, STEP before INIT).
 *
 *   HELLO  -> sizes, calibration, model name; resets the expected sequence number to HELLO's + 1
 *   INIT   -> the parameter struct's bytes; <model>_init, <model>_param_check
 *   STEP   -> meas, ref; <model>_step timed with the port's counter; status, counts, stack, cmd, log
 *
 * No heap, no stdio: the controller's structs and the frame buffers are static.
 */
#include <stdint.h>
#include <string.h>

#include "pil_config.h"
#include "pil_port.h"
#include "sg_pil_protocol.h"

#define PIL_REQ_MAX (sizeof(sg_ctrl_params_t) > sizeof(pil_real_t) * (SG_NMEAS + SG_NREF) \
                     ? sizeof(sg_ctrl_params_t) : sizeof(pil_real_t) * (SG_NMEAS + SG_NREF))
#define PIL_STEP_REPLY (SG_PIL_STEP_FIXED + sizeof(pil_real_t) * SG_NU + sizeof(double) * PIL_NLOG)
#define PIL_REPLY_MAX (PIL_STEP_REPLY > SG_PIL_HELLO_FIXED + SG_PIL_NAME_MAX ? PIL_STEP_REPLY \
                       : SG_PIL_HELLO_FIXED + SG_PIL_NAME_MAX)
#define PIL_OVERHEAD_SAMPLES 8              /* empty counter read pairs at boot (their minimum is subtracted) */

/* compile-time checks (C99 has no _Static_assert): a negative array size fails the build */
typedef char pil_check_params_fit_a_frame[(sizeof(sg_ctrl_params_t) <= SG_PIL_LEN_MAX) ? 1 : -1];
typedef char pil_check_name_fits[(sizeof(PIL_MODEL_NAME) - 1u <= SG_PIL_NAME_MAX) ? 1 : -1];

static sg_ctrl_params_t g_params;
static sg_ctrl_state_t g_state;
static pil_real_t g_cmd[SG_NU];            /* the command the controller holds between steps */
static uint8_t g_rx[SG_PIL_HEADER_BYTES + PIL_REQ_MAX + SG_PIL_CRC_BYTES];
static uint8_t g_tx[SG_PIL_OVERHEAD + PIL_REPLY_MAX];
static uint32_t g_overhead_ticks;

static void send(uint32_t type, uint32_t seq, size_t len)
{
    const size_t n = sg_pil_encode(g_tx, sizeof(g_tx), type, seq, g_tx + SG_PIL_HEADER_BYTES, len);
    uart_write(g_tx, n);
}

static void send_error(uint32_t code, uint32_t type, uint32_t seq, uint32_t expected)
{
    uint8_t *p = g_tx + SG_PIL_HEADER_BYTES;
    p[0] = (uint8_t)code;
    p[1] = (uint8_t)type;
    sg_pil_put_u16(p + 2, expected & 0xFFFFu);
    send(SG_PIL_ERROR, seq, 4u);
}

static void reply_hello(uint32_t seq)
{
    uint8_t *p = g_tx + SG_PIL_HEADER_BYTES;
    const size_t nlen = sizeof(PIL_MODEL_NAME) - 1u;
    sg_pil_put_u16(p + SG_PIL_HELLO_VERSION, SG_PIL_VERSION);
    sg_pil_put_u16(p + SG_PIL_HELLO_REAL, (uint32_t)sizeof(pil_real_t));
    sg_pil_put_u32(p + SG_PIL_HELLO_PARAMS, (uint32_t)(sizeof(sg_ctrl_params_t) + PIL_FAULT_PARAMS_DELTA));
    sg_pil_put_u32(p + SG_PIL_HELLO_STATE, (uint32_t)sizeof(sg_ctrl_state_t));
    sg_pil_put_u16(p + SG_PIL_HELLO_NMEAS, SG_NMEAS);
    sg_pil_put_u16(p + SG_PIL_HELLO_NREF, SG_NREF);
    sg_pil_put_u16(p + SG_PIL_HELLO_NU, SG_NU);
    sg_pil_put_u16(p + SG_PIL_HELLO_NLOG, PIL_NLOG);
    sg_pil_put_u32(p + SG_PIL_HELLO_IPT, cycle_counter_ipt_milli());
    sg_pil_put_u32(p + SG_PIL_HELLO_OVERHEAD, g_overhead_ticks);
    sg_pil_put_u32(p + SG_PIL_HELLO_CPUID, port_cpuid());
    sg_pil_put_u32(p + SG_PIL_HELLO_STACK, port_stack_size());
    p[SG_PIL_HELLO_NAME_LEN] = (uint8_t)nlen;
    memcpy(p + SG_PIL_HELLO_FIXED, PIL_MODEL_NAME, nlen);
    send(SG_PIL_HELLO | SG_PIL_REPLY, seq, SG_PIL_HELLO_FIXED + nlen);
}

static void reply_init(uint32_t seq, const uint8_t *payload)
{
    uint8_t *p = g_tx + SG_PIL_HEADER_BYTES;
    int32_t status, check;
    memcpy(&g_params, payload, sizeof(g_params));
    status = (int32_t)PIL_CTRL_INIT(&g_params, &g_state);
    check = (int32_t)PIL_CTRL_PARAM_CHECK(&g_params);
    memset(g_cmd, 0, sizeof(g_cmd));
    sg_pil_put_u32(p, (uint32_t)status);
    sg_pil_put_u32(p + 4, (uint32_t)check);
    send(SG_PIL_INIT | SG_PIL_REPLY, seq, 8u);
}

static void reply_step(uint32_t seq, const uint8_t *payload, uint32_t nstep)
{
    pil_real_t meas[SG_NMEAS], ref[SG_NREF > 0 ? SG_NREF : 1];
    double log[PIL_NLOG > 0 ? PIL_NLOG : 1];
    uint8_t *p = g_tx + SG_PIL_HEADER_BYTES;
    uint32_t t0, t1, ticks;
    int32_t status;
    memcpy(meas, payload, sizeof(pil_real_t) * SG_NMEAS);
    memcpy(ref, payload + sizeof(pil_real_t) * SG_NMEAS, sizeof(pil_real_t) * SG_NREF);
    t0 = cycle_counter_read();
    status = (int32_t)PIL_CTRL_STEP(&g_params, &g_state, meas, ref, g_cmd);
    t1 = cycle_counter_read();
    ticks = t1 - t0;
    ticks = ticks > g_overhead_ticks ? ticks - g_overhead_ticks : 0u;
    (void)sg_ctrl_log(&g_state, log);
    sg_pil_put_u32(p, (uint32_t)status);
    sg_pil_put_u32(p + 4, (uint32_t)(((uint64_t)ticks * cycle_counter_ipt_milli() + SG_PIL_IPT_SCALE / 2u) /
                                     SG_PIL_IPT_SCALE));
    sg_pil_put_u32(p + 8, ticks);
    sg_pil_put_u32(p + 12, port_stack_high_water());
    memcpy(p + SG_PIL_STEP_FIXED, g_cmd, sizeof(g_cmd));
    memcpy(p + SG_PIL_STEP_FIXED + sizeof(g_cmd), log, sizeof(double) * PIL_NLOG);
    {
        const size_t n = sg_pil_encode(g_tx, sizeof(g_tx), SG_PIL_STEP | SG_PIL_REPLY, seq, p, PIL_STEP_REPLY);
#if PIL_FAULT_CORRUPT_REPLY_STEP > 0
        if (nstep == (uint32_t)PIL_FAULT_CORRUPT_REPLY_STEP) {
            g_tx[n - 1u] ^= 0x01u;
        }
#else
        (void)nstep;
#endif
        uart_write(g_tx, n);
    }
}

int main(void)
{
    sg_pil_decoder_t dec;
    uint32_t expected = 0u, nstep = 0u;
    int hello = 0, initialised = 0, i;
    uart_init();
    cycle_counter_start();
    g_overhead_ticks = 0xFFFFFFFFu;
    for (i = 0; i < PIL_OVERHEAD_SAMPLES; ++i) {
        const uint32_t a = cycle_counter_read();
        const uint32_t b = cycle_counter_read();
        if (b - a < g_overhead_ticks) {
            g_overhead_ticks = b - a;
        }
    }
    sg_pil_decoder_init(&dec, g_rx, sizeof(g_rx));
    for (;;) {
        const int res = sg_pil_feed(&dec, uart_read_byte());
        if (res == SG_PIL_MORE) {
            continue;
        }
        if (res == SG_PIL_BAD_CRC) {
            send_error(SG_PIL_ERR_CRC, dec.type, dec.seq, expected);
            continue;
        }
        if (res == SG_PIL_TOO_LONG) {
            send_error(SG_PIL_ERR_LENGTH, dec.type, dec.seq, expected);
            continue;
        }
        if (dec.type == SG_PIL_HELLO) {
            expected = (dec.seq + 1u) & 0xFFFFu;
            hello = 1;
            reply_hello(dec.seq);
            continue;
        }
        if (!hello || dec.seq != expected) {
            send_error(hello ? SG_PIL_ERR_SEQ : SG_PIL_ERR_STATE, dec.type, dec.seq, expected);
            continue;
        }
        expected = (expected + 1u) & 0xFFFFu;
        if (dec.type == SG_PIL_INIT) {
            if (dec.len != sizeof(sg_ctrl_params_t)) {
                send_error(SG_PIL_ERR_LENGTH, dec.type, dec.seq, expected);
                continue;
            }
            reply_init(dec.seq, dec.payload);
            initialised = 1;
        } else if (dec.type == SG_PIL_STEP) {
            if (!initialised) {
                send_error(SG_PIL_ERR_STATE, dec.type, dec.seq, expected);
            } else if (dec.len != sizeof(pil_real_t) * (SG_NMEAS + SG_NREF)) {
                send_error(SG_PIL_ERR_LENGTH, dec.type, dec.seq, expected);
            } else {
                ++nstep;
                reply_step(dec.seq, dec.payload, nstep);
#if PIL_FAULT_HANG_AFTER_STEPS > 0
                if (nstep >= (uint32_t)PIL_FAULT_HANG_AFTER_STEPS) {
                    for (;;) {
                    }
                }
#endif
            }
        } else {
            send_error(SG_PIL_ERR_TYPE, dec.type, dec.seq, expected);
        }
    }
}
