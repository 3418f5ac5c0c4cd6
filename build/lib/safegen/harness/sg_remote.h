/* sg_remote.h -- the harness's remote controller (processor-in-the-loop, docs/pil.md): the controller runs
 * on a Cortex-M (QEMU or a board), the harness keeps the plant, the sensor and the scenario and exchanges
 * one STEP frame (sg_pil_protocol.h) per control step over a file descriptor.
 *
 * The transport is a file descriptor: a Unix socket (QEMU's `-chardev socket,server=on`) when PATH is a
 * socket, else PATH is opened as a device (a serial port configured beforehand, e.g. `stty -F /dev/ttyACM0
 * 115200 raw -echo`).  Every failure -- bad CRC, wrong sequence number or type, an ERROR frame, no complete
 * reply within the timeout, end of file (QEMU exited) -- prints one line on stderr and ends the run with
 * exit status SG_REMOTE_EXIT; the harness never holds a command silently.
 *
 * Include after sg_common.h.  POSIX (poll, sockets): the harness defines _POSIX_C_SOURCE 200809L.
 */
#ifndef SG_REMOTE_H
#define SG_REMOTE_H

#include <fcntl.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include "sg_pil_protocol.h"

#define SG_REMOTE_EXIT 3                 /* exit status of a PIL protocol or transport failure */
#define SG_REMOTE_TIMEOUT_MS 10000       /* default time a reply may take */
/* controller quantities the firmware logs per step (the columns after the scenario signals) */
#define SG_REMOTE_NLOG (SG_NCOLS - 1 - SG_NX - SG_NU - SG_NREF - SG_NSIG_USED)
#define SG_REMOTE_REAL_MAX 8u            /* widest controller real (double) */
#define SG_REMOTE_BUF (sizeof(sg_ctrl_params_t) + SG_PIL_OVERHEAD + SG_PIL_HELLO_FIXED + SG_PIL_NAME_MAX + \
                       SG_PIL_STEP_FIXED + SG_REMOTE_REAL_MAX * (SG_NMEAS + SG_NREF + SG_NU + SG_REMOTE_NLOG))
#define SG_REMOTE_CHUNK 4096u            /* bytes read from the descriptor at once */

typedef struct {
    int fd;
    int failed;                          /* a failure was reported: the run ends */
    uint32_t seq;                        /* sequence number of the next request */
    int timeout_ms;
    unsigned real_size;                  /* the controller's real type on the host (4 or 8) */
    long corrupt_step;                   /* test hook: flip a payload byte of this STEP request (-1: none) */
    long steps;                          /* STEP requests sent */
    sg_pil_decoder_t dec;
    uint8_t tx[SG_REMOTE_BUF];
    uint8_t rx[SG_REMOTE_BUF];
    uint8_t in[SG_REMOTE_CHUNK];
    size_t in_pos, in_len;
    /* from HELLO */
    uint32_t ipt_milli, overhead_ticks, cpuid, stack_reserved, params_bytes, state_bytes;
    char name[SG_PIL_NAME_MAX + 1];
    /* from the last STEP reply */
    uint32_t instructions, ticks, stack_high_water;
    double log[SG_REMOTE_NLOG + 1];
} sg_remote_t;

static int sg_remote_fail(sg_remote_t *r, const char *what, const char *detail)
{
    r->failed = 1;
    fprintf(stderr, SG_PROGRAM " (%s): PIL: %s%s%s\n", SG_MODEL_NAME, what, detail ? ": " : "", detail ? detail : "");
    return SG_REMOTE_EXIT;
}

/* Open the transport: a Unix socket (connect) or a device/file (open read-write). */
static int sg_remote_open(sg_remote_t *r, const char *path)
{
    struct stat st;
    memset(&r->dec, 0, sizeof(r->dec));
    r->fd = -1;
    r->failed = 0;
    r->seq = 0;
    r->steps = 0;
    r->in_pos = r->in_len = 0;
    r->stack_high_water = 0;
    sg_pil_decoder_init(&r->dec, r->rx, sizeof(r->rx));
    if (stat(path, &st) != 0) {
        return sg_remote_fail(r, "no such socket or device", path);
    }
    if (S_ISSOCK(st.st_mode)) {
        struct sockaddr_un addr;
        if (strlen(path) >= sizeof(addr.sun_path)) {
            return sg_remote_fail(r, "socket path too long", path);
        }
        memset(&addr, 0, sizeof(addr));
        addr.sun_family = AF_UNIX;
        strcpy(addr.sun_path, path);
        r->fd = socket(AF_UNIX, SOCK_STREAM, 0);
        if (r->fd < 0 || connect(r->fd, (const struct sockaddr *)&addr, sizeof(addr)) != 0) {
            return sg_remote_fail(r, "cannot connect to the socket", path);
        }
    } else {
        r->fd = open(path, O_RDWR | O_NOCTTY);
        if (r->fd < 0) {
            return sg_remote_fail(r, "cannot open the device", path);
        }
    }
    return 0;
}

static int sg_remote_write_all(sg_remote_t *r, const uint8_t *p, size_t n)
{
    while (n > 0) {
        const ssize_t w = write(r->fd, p, n);
        if (w < 0 && errno == EINTR) {
            continue;
        }
        if (w <= 0) {
            return sg_remote_fail(r, "write to the firmware failed (QEMU or the board gone?)", strerror(errno));
        }
        p += w;
        n -= (size_t)w;
    }
    return 0;
}

static const char *sg_remote_error_name(uint32_t code)
{
    switch (code) {
    case SG_PIL_ERR_CRC: return "bad CRC";
    case SG_PIL_ERR_SEQ: return "wrong sequence number";
    case SG_PIL_ERR_LENGTH: return "wrong payload length";
    case SG_PIL_ERR_TYPE: return "unknown frame type";
    case SG_PIL_ERR_STATE: return "frame out of order (STEP before INIT)";
    default: return "unknown error code";
    }
}

/* Send one request and wait for its reply (type | SG_PIL_REPLY, same sequence number).  On success the
 * reply is r->dec (payload, len).  Returns 0 or SG_REMOTE_EXIT after a message. */
static int sg_remote_exchange(sg_remote_t *r, uint32_t type, const uint8_t *payload, size_t len, int corrupt)
{
    char msg[160];
    const uint32_t seq = r->seq;
    const int64_t deadline = now_ns() + (int64_t)r->timeout_ms * 1000000LL;
    size_t n = sg_pil_encode(r->tx, sizeof(r->tx), type, seq, payload, len);
    if (n == 0) {
        return sg_remote_fail(r, "request does not fit the frame buffer", 0);
    }
    if (corrupt) {
        r->tx[SG_PIL_HEADER_BYTES] ^= 0x01u;  /* after the CRC was computed: the firmware must notice */
    }
    r->seq = (r->seq + 1u) & 0xFFFFu;
    if (sg_remote_write_all(r, r->tx, n) != 0) {
        return SG_REMOTE_EXIT;
    }
    for (;;) {
        while (r->in_pos < r->in_len) {
            const int res = sg_pil_feed(&r->dec, r->in[r->in_pos++]);
            if (res == SG_PIL_MORE) {
                continue;
            }
            if (res == SG_PIL_BAD_CRC) {
                snprintf(msg, sizeof(msg), "reply to seq %u (type 0x%02x)", (unsigned)seq, (unsigned)type);
                return sg_remote_fail(r, "bad CRC in the firmware's reply", msg);
            }
            if (res == SG_PIL_TOO_LONG) {
                return sg_remote_fail(r, "the firmware's reply is longer than any valid reply", 0);
            }
            if (r->dec.type == SG_PIL_ERROR && r->dec.len >= 4u) {
                snprintf(msg, sizeof(msg), "%s (request seq %u type 0x%02x; firmware expected seq %u)",
                         sg_remote_error_name(r->dec.payload[0]), (unsigned)r->dec.seq, (unsigned)r->dec.payload[1],
                         (unsigned)sg_pil_get_u16(r->dec.payload + 2));
                return sg_remote_fail(r, "the firmware rejected a frame", msg);
            }
            if (r->dec.seq != seq || r->dec.type != (type | SG_PIL_REPLY)) {
                snprintf(msg, sizeof(msg), "got type 0x%02x seq %u, expected type 0x%02x seq %u", (unsigned)r->dec.type,
                         (unsigned)r->dec.seq, (unsigned)(type | SG_PIL_REPLY), (unsigned)seq);
                return sg_remote_fail(r, "unexpected reply", msg);
            }
            return 0;
        }
        {
            struct pollfd pfd;
            const int64_t left = deadline - now_ns();
            ssize_t got;
            int pr;
            if (left <= 0) {
                snprintf(msg, sizeof(msg), "no complete reply to seq %u (type 0x%02x) within %d ms", (unsigned)seq,
                         (unsigned)type, r->timeout_ms);
                return sg_remote_fail(r, "timeout", msg);
            }
            pfd.fd = r->fd;
            pfd.events = POLLIN;
            pfd.revents = 0;
            pr = poll(&pfd, 1, (int)((left + 999999LL) / 1000000LL));
            if (pr < 0 && errno == EINTR) {
                continue;
            }
            if (pr < 0) {
                return sg_remote_fail(r, "poll failed", strerror(errno));
            }
            if (pr == 0) {
                continue;  /* the deadline check above reports the timeout */
            }
            got = read(r->fd, r->in, sizeof(r->in));
            if (got < 0 && errno == EINTR) {
                continue;
            }
            if (got <= 0) {
                return sg_remote_fail(r, "the firmware's end closed (QEMU exited or the port went away)",
                                      got < 0 ? strerror(errno) : "end of file");
            }
            r->in_pos = 0;
            r->in_len = (size_t)got;
        }
    }
}

/* HELLO: the firmware's sizes must be this harness's (params layout, real type, vector lengths). */
static int sg_remote_hello(sg_remote_t *r)
{
    const uint8_t *p;
    char msg[200];
    uint32_t nlen;
    if (sg_remote_exchange(r, SG_PIL_HELLO, 0, 0, 0) != 0) {
        return SG_REMOTE_EXIT;
    }
    p = r->dec.payload;
    if (r->dec.len < SG_PIL_HELLO_FIXED) {
        return sg_remote_fail(r, "HELLO reply too short", 0);
    }
    nlen = p[SG_PIL_HELLO_NAME_LEN];
    if (nlen > SG_PIL_NAME_MAX || r->dec.len != SG_PIL_HELLO_FIXED + nlen) {
        return sg_remote_fail(r, "HELLO reply has a bad name length", 0);
    }
    memcpy(r->name, p + SG_PIL_HELLO_FIXED, nlen);
    r->name[nlen] = '\0';
    r->params_bytes = sg_pil_get_u32(p + SG_PIL_HELLO_PARAMS);
    r->state_bytes = sg_pil_get_u32(p + SG_PIL_HELLO_STATE);
    r->ipt_milli = sg_pil_get_u32(p + SG_PIL_HELLO_IPT);
    r->overhead_ticks = sg_pil_get_u32(p + SG_PIL_HELLO_OVERHEAD);
    r->cpuid = sg_pil_get_u32(p + SG_PIL_HELLO_CPUID);
    r->stack_reserved = sg_pil_get_u32(p + SG_PIL_HELLO_STACK);
    if (sg_pil_get_u16(p + SG_PIL_HELLO_VERSION) != SG_PIL_VERSION) {
        snprintf(msg, sizeof(msg), "firmware %u, harness %u", (unsigned)sg_pil_get_u16(p + SG_PIL_HELLO_VERSION),
                 (unsigned)SG_PIL_VERSION);
        return sg_remote_fail(r, "protocol version mismatch", msg);
    }
    if (strcmp(r->name, SG_MODEL_NAME) != 0) {
        return sg_remote_fail(r, "the firmware runs another model", r->name);
    }
    snprintf(msg, sizeof(msg), "firmware: params %u B, real %u B, nmeas %u, nref %u, nu %u, nlog %u; harness: params "
             "%u B, real %u B, nmeas %d, nref %d, nu %d, nlog %d", (unsigned)r->params_bytes,
             (unsigned)sg_pil_get_u16(p + SG_PIL_HELLO_REAL), (unsigned)sg_pil_get_u16(p + SG_PIL_HELLO_NMEAS),
             (unsigned)sg_pil_get_u16(p + SG_PIL_HELLO_NREF), (unsigned)sg_pil_get_u16(p + SG_PIL_HELLO_NU),
             (unsigned)sg_pil_get_u16(p + SG_PIL_HELLO_NLOG), (unsigned)sizeof(sg_ctrl_params_t), r->real_size,
             SG_NMEAS, SG_NREF, SG_NU, SG_REMOTE_NLOG);
    if (r->params_bytes != sizeof(sg_ctrl_params_t) || sg_pil_get_u16(p + SG_PIL_HELLO_REAL) != r->real_size ||
        sg_pil_get_u16(p + SG_PIL_HELLO_NMEAS) != SG_NMEAS || sg_pil_get_u16(p + SG_PIL_HELLO_NREF) != SG_NREF ||
        sg_pil_get_u16(p + SG_PIL_HELLO_NU) != SG_NU || sg_pil_get_u16(p + SG_PIL_HELLO_NLOG) != SG_REMOTE_NLOG) {
        return sg_remote_fail(r, "HELLO sizes differ from this harness's, refused", msg);
    }
    if (r->ipt_milli == 0u) {
        return sg_remote_fail(r, "HELLO carries no counter calibration", 0);
    }
    return 0;
}

/* INIT: send the parameter struct's bytes (identical layout, checked by HELLO's size and at build time).
 * Returns the controller's init status (>= 0) or -1 after a protocol failure. */
static int sg_remote_init(sg_remote_t *r, const sg_ctrl_params_t *cp, int *param_check)
{
    if (sg_remote_exchange(r, SG_PIL_INIT, (const uint8_t *)cp, sizeof(*cp), 0) != 0) {
        return -1;
    }
    if (r->dec.len != 8u) {
        sg_remote_fail(r, "INIT reply has a wrong length", 0);
        return -1;
    }
    *param_check = (int)(int32_t)sg_pil_get_u32(r->dec.payload + 4);
    return (int)(int32_t)sg_pil_get_u32(r->dec.payload);
}

static void sg_remote_put_real(sg_remote_t *r, uint8_t *at, double v)
{
    if (r->real_size == sizeof(float)) {
        const float f = sg_float_saturated(v);   /* sg_common.h */
        memcpy(at, &f, sizeof(f));
    } else {
        memcpy(at, &v, sizeof(v));
    }
}

static double sg_remote_get_real(const sg_remote_t *r, const uint8_t *at)
{
    if (r->real_size == sizeof(float)) {
        float f;
        memcpy(&f, at, sizeof(f));
        return (double)f;
    }
    {
        double d;
        memcpy(&d, at, sizeof(d));
        return d;
    }
}

/* STEP: meas, ref -> status, cmd u (written only when the reply arrived), the step's instructions, stack
 * and the controller's logged quantities.  Returns the status (>= 0) or -1 after a protocol failure. */
static int sg_remote_step(sg_remote_t *r, const double *meas, const double *ref, double *u)
{
    uint8_t req[SG_REMOTE_REAL_MAX * (SG_NMEAS + SG_NREF + 1)];
    const size_t rs = r->real_size;
    const size_t want = SG_PIL_STEP_FIXED + rs * SG_NU + sizeof(double) * (size_t)SG_REMOTE_NLOG;
    const uint8_t *p;
    int i, status;
    for (i = 0; i < SG_NMEAS; ++i) {
        sg_remote_put_real(r, req + rs * (size_t)i, meas[i]);
    }
    for (i = 0; i < SG_NREF; ++i) {
        sg_remote_put_real(r, req + rs * (size_t)(SG_NMEAS + i), ref[i]);
    }
    if (sg_remote_exchange(r, SG_PIL_STEP, req, rs * (size_t)(SG_NMEAS + SG_NREF), r->steps == r->corrupt_step) != 0) {
        return -1;
    }
    ++r->steps;
    if (r->dec.len != want) {
        sg_remote_fail(r, "STEP reply has a wrong length", 0);
        return -1;
    }
    p = r->dec.payload;
    status = (int)(int32_t)sg_pil_get_u32(p);
    r->instructions = sg_pil_get_u32(p + 4);
    r->ticks = sg_pil_get_u32(p + 8);
    r->stack_high_water = sg_pil_get_u32(p + 12);
    for (i = 0; i < SG_NU; ++i) {
        u[i] = sg_remote_get_real(r, p + SG_PIL_STEP_FIXED + rs * (size_t)i);
    }
    for (i = 0; i < SG_REMOTE_NLOG; ++i) {
        memcpy(&r->log[i], p + SG_PIL_STEP_FIXED + rs * SG_NU + sizeof(double) * (size_t)i, sizeof(double));
    }
    return status;
}

/* The controller quantities of the last STEP reply (what sg_ctrl_log gives in a local run). */
static int sg_remote_log(const sg_remote_t *r, double *out)
{
    if (SG_REMOTE_NLOG > 0) {
        memcpy(out, r->log, sizeof(double) * (size_t)SG_REMOTE_NLOG);
    }
    return SG_REMOTE_NLOG;
}

#endif /* SG_REMOTE_H */
