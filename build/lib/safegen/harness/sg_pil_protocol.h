/* sg_pil_protocol.h -- the framed protocol of safegen's processor-in-the-loop mode (docs/pil.md).
 *
 * Shared, unchanged, by the host harness (sg_harness.c --remote) and the firmware (pil_main.c).  Pure C99:
 * no allocation, no stdio, no globals; every function is static inline (each program uses the subset it needs).
 *
 * Frame (all integers little-endian):
 *   [SG_PIL_SOF] [type u8] [seq u16] [len u16] [payload: len bytes] [crc u32]
 * crc = CRC-32 (IEEE 802.3: reflected polynomial 0xEDB88320, initial value and final XOR 0xFFFFFFFF; the
 * CRC of zlib, Ethernet and PNG) over type, seq, len and the payload -- everything but SOF and the CRC.
 * A reply carries the sequence number of its request.
 */
#ifndef SG_PIL_PROTOCOL_H
#define SG_PIL_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>
#include <string.h>

#define SG_PIL_VERSION 1u          /* protocol version, in HELLO */
#define SG_PIL_SOF 0xA5u           /* start-of-frame byte */
#define SG_PIL_HEADER_BYTES 6u     /* SOF, type, seq (2), len (2) */
#define SG_PIL_CRC_BYTES 4u
#define SG_PIL_OVERHEAD (SG_PIL_HEADER_BYTES + SG_PIL_CRC_BYTES)
#define SG_PIL_LEN_MAX 65535u      /* len is a u16 */
#define SG_PIL_CRC32_POLY 0xEDB88320u  /* IEEE 802.3 CRC-32, reflected form */
#define SG_PIL_CRC32_INIT 0xFFFFFFFFu
#define SG_PIL_NAME_MAX 48u        /* longest model name carried by HELLO */

/* Frame types: requests (host -> firmware) and their replies (request | SG_PIL_REPLY). */
#define SG_PIL_HELLO 0x01u         /* request: empty payload; reply: struct below */
#define SG_PIL_INIT 0x02u          /* request: the raw parameter struct; reply: i32 status, i32 param_check */
#define SG_PIL_STEP 0x03u          /* request: meas[NMEAS], ref[NREF] (controller real); reply: see below */
#define SG_PIL_REPLY 0x80u
#define SG_PIL_ERROR 0x7Fu         /* firmware -> host: u8 code, u8 type of the offending frame, u16 expected seq */

/* Error codes of an ERROR frame. */
#define SG_PIL_ERR_CRC 1u          /* CRC mismatch */
#define SG_PIL_ERR_SEQ 2u          /* sequence number not the expected one */
#define SG_PIL_ERR_LENGTH 3u       /* payload length wrong for the type, or too long for the buffer */
#define SG_PIL_ERR_TYPE 4u         /* unknown frame type */
#define SG_PIL_ERR_STATE 5u        /* STEP before a successful INIT, or INIT before HELLO */

/* HELLO reply payload, in this order (offsets in bytes): */
#define SG_PIL_HELLO_VERSION 0u       /* u16 protocol version */
#define SG_PIL_HELLO_REAL 2u          /* u16 size of the controller's real type (4 or 8) */
#define SG_PIL_HELLO_PARAMS 4u        /* u32 sizeof(params struct) on the target */
#define SG_PIL_HELLO_STATE 8u         /* u32 sizeof(state struct) on the target */
#define SG_PIL_HELLO_NMEAS 12u        /* u16 */
#define SG_PIL_HELLO_NREF 14u         /* u16 */
#define SG_PIL_HELLO_NU 16u           /* u16 */
#define SG_PIL_HELLO_NLOG 18u         /* u16 logged controller quantities (doubles) per STEP reply */
#define SG_PIL_HELLO_IPT 20u          /* u32 calibration: instructions per counter tick x SG_PIL_IPT_SCALE */
#define SG_PIL_HELLO_OVERHEAD 24u     /* u32 counter ticks of an empty start/read pair (subtracted) */
#define SG_PIL_HELLO_CPUID 28u        /* u32 the core's CPUID register (0 if the port has none) */
#define SG_PIL_HELLO_STACK 32u        /* u32 bytes of stack the firmware reserves */
#define SG_PIL_HELLO_NAME_LEN 36u     /* u8 length of the model name, then the name (no NUL) */
#define SG_PIL_HELLO_FIXED 37u
#define SG_PIL_IPT_SCALE 1000u

/* STEP reply payload: i32 status, u32 instructions, u32 ticks, u32 stack high-water [bytes],
 * cmd[NU] (controller real), log[NLOG] (double). */
#define SG_PIL_STEP_FIXED 16u

/* ---------------------------------------------------------------- little-endian fields */
static inline void sg_pil_put_u16(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)((v >> 8) & 0xFFu);
}

static inline void sg_pil_put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)((v >> 8) & 0xFFu);
    p[2] = (uint8_t)((v >> 16) & 0xFFu);
    p[3] = (uint8_t)((v >> 24) & 0xFFu);
}

static inline uint32_t sg_pil_get_u16(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8);
}

static inline uint32_t sg_pil_get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

/* ---------------------------------------------------------------- CRC-32 (bitwise: no table in flash) */
static inline uint32_t sg_pil_crc32_update(uint32_t crc, const uint8_t *p, size_t n)
{
    size_t i;
    int b;
    for (i = 0; i < n; ++i) {
        crc ^= (uint32_t)p[i];
        for (b = 0; b < 8; ++b) {
            crc = (crc & 1u) ? ((crc >> 1) ^ SG_PIL_CRC32_POLY) : (crc >> 1);
        }
    }
    return crc;
}

static inline uint32_t sg_pil_crc32(const uint8_t *p, size_t n)
{
    return sg_pil_crc32_update(SG_PIL_CRC32_INIT, p, n) ^ SG_PIL_CRC32_INIT;
}

/* Write a whole frame into out (capacity cap); the payload is copied from payload (may be 0 when
 * len == 0, or already in place at out + SG_PIL_HEADER_BYTES).  Returns the frame's length, or 0 if it does
 * not fit. */
static inline size_t sg_pil_encode(uint8_t *out, size_t cap, uint32_t type, uint32_t seq, const uint8_t *payload,
                            size_t len)
{
    const size_t total = len + SG_PIL_OVERHEAD;
    if (len > SG_PIL_LEN_MAX || total > cap) {
        return 0;
    }
    out[0] = (uint8_t)SG_PIL_SOF;
    out[1] = (uint8_t)(type & 0xFFu);
    sg_pil_put_u16(out + 2, seq & 0xFFFFu);
    sg_pil_put_u16(out + 4, (uint32_t)len);
    if (len > 0u && payload != 0 && payload != out + SG_PIL_HEADER_BYTES) {
        (void)memmove(out + SG_PIL_HEADER_BYTES, payload, len);
    }
    sg_pil_put_u32(out + SG_PIL_HEADER_BYTES + len, sg_pil_crc32(out + 1, SG_PIL_HEADER_BYTES - 1u + len));
    return total;
}

/* ---------------------------------------------------------------- incremental decoder */
#define SG_PIL_RX_HUNT 0           /* waiting for SOF (other bytes are skipped) */
#define SG_PIL_RX_HEADER 1
#define SG_PIL_RX_BODY 2

/* Result of sg_pil_feed. */
#define SG_PIL_MORE 0              /* need more bytes */
#define SG_PIL_FRAME 1             /* a frame with a good CRC is in the decoder */
#define SG_PIL_BAD_CRC 2           /* a complete frame whose CRC does not match (type/seq are set) */
#define SG_PIL_TOO_LONG 3          /* the header announces more payload than the buffer holds */

typedef struct {
    uint8_t *buf;                  /* caller-owned: header (without SOF) + payload + CRC */
    size_t cap;
    size_t have;                   /* bytes of the current frame received after SOF */
    size_t need;                   /* bytes after SOF the current frame has */
    int phase;
    uint32_t type, seq, len;       /* of the last complete frame */
    const uint8_t *payload;
} sg_pil_decoder_t;

static inline void sg_pil_decoder_init(sg_pil_decoder_t *d, uint8_t *buf, size_t cap)
{
    d->buf = buf;
    d->cap = cap;
    d->have = 0;
    d->need = 0;
    d->phase = SG_PIL_RX_HUNT;
    d->type = 0;
    d->seq = 0;
    d->len = 0;
    d->payload = buf + (SG_PIL_HEADER_BYTES - 1u);
}

/* Feed one received byte.  Returns SG_PIL_MORE until a frame is complete, then SG_PIL_FRAME (or
 * SG_PIL_BAD_CRC / SG_PIL_TOO_LONG); the decoder is then ready for the next frame. */
static inline int sg_pil_feed(sg_pil_decoder_t *d, uint8_t byte)
{
    const size_t hdr = SG_PIL_HEADER_BYTES - 1u;   /* after SOF: type, seq, len */
    if (d->phase == SG_PIL_RX_HUNT) {
        if (byte == (uint8_t)SG_PIL_SOF) {
            d->phase = SG_PIL_RX_HEADER;
            d->have = 0;
        }
        return SG_PIL_MORE;
    }
    if (d->have < d->cap) {
        d->buf[d->have] = byte;
    }
    ++d->have;
    if (d->phase == SG_PIL_RX_HEADER) {
        if (d->have < hdr) {
            return SG_PIL_MORE;
        }
        d->type = d->buf[0];
        d->seq = sg_pil_get_u16(d->buf + 1);
        d->len = sg_pil_get_u16(d->buf + 3);
        d->need = hdr + d->len + SG_PIL_CRC_BYTES;
        if (d->need > d->cap) {
            d->phase = SG_PIL_RX_HUNT;
            return SG_PIL_TOO_LONG;
        }
        d->phase = SG_PIL_RX_BODY;
        return SG_PIL_MORE;
    }
    if (d->have < d->need) {
        return SG_PIL_MORE;
    }
    d->phase = SG_PIL_RX_HUNT;
    d->payload = d->buf + hdr;
    return sg_pil_crc32(d->buf, hdr + d->len) == sg_pil_get_u32(d->buf + hdr + d->len) ? SG_PIL_FRAME
                                                                                    : SG_PIL_BAD_CRC;
}

#endif /* SG_PIL_PROTOCOL_H */
