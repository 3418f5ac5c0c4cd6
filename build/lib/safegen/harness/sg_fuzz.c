/* sg_fuzz.c -- safegen's fuzz driver: the generated step contract under injected faults (generic over
 * models; bound through sg_harness_config.h like sg_harness.c, with which it shares sg_common.h).
 *
 * An episode is a *case*, drawn from SplitMix64 seeded by (seed, episode) and then executed without
 * further randomness (so `--replay` of a written case does exactly the same):
 *   - init trials: controller parameters (rows "ctrl." of sg_param_table) set to NaN, +-Inf, 0, negative,
 *     huge, denormal or rescaled values (integers: INT_MIN, INT_MAX, 0, -1, +-2^30, nominal +- 1), passed
 *     to init; after a rejected init two steps must answer not_initialised;
 *   - a closed-loop run of `length` steps with the scenario's or the last accepted trial's parameters:
 *     the scenario's reference and sensor at t_k = k h, the generated plant integrated by RK4 with the
 *     controller's command (held on a failure status); at chosen steps measurement / reference entries
 *     are replaced by NaN, +-Inf, +-1e30, +-DBL_MAX, denormals, zeros or wide random values, or get small
 *     random offsets; reference jumps add a lasting offset.  The run ends early when the plant state is
 *     no longer finite.
 * Every call is checked against the contract (codegen/status.py): init returns ok or bad_params; after a
 * failed init, step returns not_initialised; on ok / advisory the command is finite; on a failure
 * status the command output equals the previous command byte for byte (and is finite: the last *valid*
 * command) and the controller state outside its scratch member `work` is byte-identical to before the
 * call; a step after a successful init does not answer not_initialised, and every status is a known
 * code.  The command buffer is filled with a NaN pattern before every call, so a step that does not write
 * its output is caught.  A sanitizer report
 * (compiled with -fsanitize=address,undefined -fno-sanitize-recover=all by `safegen fuzz`) or a signal
 * ends the process: the line "episode E" printed before each episode names the case, and its replay
 * with --trace prints every call's inputs before the call, so the last one printed is the failing call.
 *
 * Usage: fuzz --params FILE [--seed K] [--first-episode E] [--steps N] [--seconds S] [--max-len L]
 *             [--max-violations V] [--episode-seconds W]   run episodes E, E+1, ... until N steps or S
 *                                                  seconds (SIGALRM ends an episode running W seconds)
 *        fuzz --params FILE --replay CASE [--trace]  run one written case
 *        fuzz --params FILE [--seed K] [--max-len L] --print-case E   print the case of episode E
 * Output (stdout): "episode E" before each episode; one block "violation ... violation-end" per
 * violation (at most one per episode; the episode's case between "case-begin" and "case-end", the
 * parameters passed to init and the failing call's vectors as hex floats); at the end
 * "summary steps=... episodes=... init_trials=... violations=... next_episode=... seconds=...".
 * Exit status 0: no violation; 1: violations; 2: bad usage or input.  Driven by codegen/fuzz.py.
 * The driver may use stdio and the heap; the controller and plant code it drives use neither.
 */
#define _POSIX_C_SOURCE 199309L
#define SG_PROGRAM "fuzz"
#include <float.h>
#include <limits.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

/* The binding also offers monitors, signals and logging for the harness, which the driver does not use. */
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-function"
#include "sg_harness_config.h"
#pragma GCC diagnostic pop
#include "sg_common.h"

#define FZ_MAX_TRIALS 4     /* init trials per case */
#define FZ_MAX_PERTURB 4    /* perturbed parameter entries per trial */
#define FZ_NOT_INIT_STEPS 2 /* steps checked after a rejected init */
#define FZ_WORK_END (SG_CTRL_WORK_OFFSET + SG_CTRL_WORK_SIZE)

enum { FZ_MEAS = 0, FZ_REF = 1 };
enum { FZ_SET = 0, FZ_ADD = 1, FZ_JUMP = 2 };
static const char *const fz_target_names[] = {"meas", "ref"};
static const char *const fz_op_names[] = {"set", "add", "jump"};

typedef struct {
    int row;      /* index into sg_param_table (a controller row) */
    int elem;     /* entry of that row */
    double value; /* integers are stored exactly */
} fz_perturb_t;

typedef struct {
    long step;
    int target; /* FZ_MEAS / FZ_REF */
    int op;     /* FZ_SET: entry = value; FZ_ADD: entry += value; FZ_JUMP: ref entry += value from now on */
    int entry;
    double value;
} fz_fault_t;

typedef struct {
    unsigned long long seed;
    long episode;
    long length;      /* closed-loop steps */
    int use_accepted; /* 1: the episode runs with the last trial init accepted; 0: the scenario's parameters */
    double noise;     /* standard deviation of Gaussian noise added to every measurement entry (0: none) */
    unsigned long long noise_seed;
    int ntrials;
    int nperturb[FZ_MAX_TRIALS];
    fz_perturb_t perturb[FZ_MAX_TRIALS][FZ_MAX_PERTURB];
    long nfaults, cap;
    fz_fault_t *faults; /* ordered by step */
} fz_case_t;

static sg_params_t g_defaults;   /* the scenario's parameters (--params) */
static sg_params_t g_params;     /* those of the current call */
static sg_ctrl_state_t g_ctrl;   /* controller state (large: kept out of the stack) */
static unsigned char *g_snap;    /* state before the current step (outside work) */
static int g_status_not_init = -1, g_status_bad_params = -1;

/* totals (printed in the summary and in every violation block) */
static long g_steps, g_episodes, g_init_trials, g_violations;

/* context of the current call (for the violation block) */
enum { PH_IDLE = 0, PH_INIT, PH_STEP };
static const fz_case_t *g_case;
static int g_phase, g_trial;
static long g_step;
static const double *g_meas, *g_ref;
static int g_trace; /* --trace: print every call's inputs before making it (a crash ends the process) */

/* ------------------------------------------------------------------ random source */
static unsigned long long g_rng;
#ifdef SG_LIBFUZZER
static const uint8_t *g_data; /* libFuzzer's input: consumed first (8 bytes a draw), then SplitMix64 */
static size_t g_data_len;
#endif

static unsigned long long rnd(void)
{
#ifdef SG_LIBFUZZER
    if (g_data_len > 0) {
        unsigned long long v = 0;
        size_t i, n = g_data_len < 8 ? g_data_len : 8;
        for (i = 0; i < n; ++i) v = (v << 8) | g_data[i];
        g_data += n;
        g_data_len -= n;
        return v; /* the input's own bits: libFuzzer's comparisons steer every choice */
    }
#endif
    return sg_splitmix64(&g_rng);
}

static double unif(void) { return (double)(rnd() >> 11) * (1.0 / 9007199254740992.0); }
static long below(long n) { return (long)(rnd() % (unsigned long long)n); }
static double sgn(void) { return (rnd() & 1ULL) ? -1.0 : 1.0; }
static double pow10u(double lo, double hi) { return pow(10.0, lo + (hi - lo) * unif()); }

static int fz_finite(double v) /* by the bits: also under -ffinite-math-only */
{
    uint64_t b;
    memcpy(&b, &v, sizeof(b));
    return ((b >> 52) & 0x7ffULL) != 0x7ffULL;
}

/* A hostile value for a measurement or reference entry (op FZ_SET). */
static double hostile_value(void)
{
    switch (below(12)) {
    case 0: return NAN;
    case 1: return -NAN;
    case 2: return INFINITY;
    case 3: return -INFINITY;
    case 4: return sgn() * 1e30;
    case 5: return sgn() * DBL_MAX;
    case 6: return sgn() * ldexp(1.0, -1074);                     /* smallest denormal */
    case 7: return sgn() * ldexp(unif(), -1022);                  /* random denormal */
    case 8: return (rnd() & 1ULL) ? 0.0 : -0.0;
    case 9: return sgn() * pow10u(-300.0, 300.0);                 /* anything */
    case 10: return sgn() * pow10u(-3.0, 3.0);                     /* plausible magnitude, random */
    default: return sgn() * ldexp(1.0, (int)below(2098) - 1074);  /* a power of two, denormal to huge */
    }
}

/* ------------------------------------------------------------------ parameter table */
/* Entry j of parameter row e of *params, as a double. */
static double sg_param_load(const sg_params_t *params, const sg_param_entry_t *e, int j)
{
    const char *at = (const char *)params + e->offset;
    switch (e->kind) {
    case SG_PARAM_INT: return (double)((const int *)at)[j];
    case SG_PARAM_FLOAT: return (double)((const float *)at)[j];
    default: return ((const double *)at)[j];
    }
}

/* Bytes of one entry of row e. */
static size_t sg_param_elem_size(const sg_param_entry_t *e)
{
    return e->kind == SG_PARAM_INT ? sizeof(int) : (e->kind == SG_PARAM_FLOAT ? sizeof(float) : sizeof(double));
}

static int is_ctrl_row(int r)
{
    const sg_param_entry_t *e = &sg_param_table[r];
    const size_t elem = sg_param_elem_size(e);
    return e->offset + (size_t)e->size * elem <= sizeof(sg_ctrl_params_t); /* ctrl is sg_params_t's first member */
}

static double param_get(const sg_params_t *p, int r, int j)
{
    return sg_param_load(p, &sg_param_table[r], j);
}

static void param_set(sg_params_t *p, int r, int j, double v)
{
    sg_param_store(p, &sg_param_table[r], j, v);
}

static int g_ctrl_rows[SG_NPARAM_ENTRIES], g_nctrl_rows, g_int_rows[SG_NPARAM_ENTRIES], g_nint_rows;
static int g_real_rows[SG_NPARAM_ENTRIES];

#define FZ_INT_CLASSES 8    /* value classes of an integer entry (a random one follows them) */
#define FZ_REAL_CLASSES 10  /* ... of a real entry (a random rescaling follows them) */

/* Value class `cls` for entry j of parameter row r (cls past the fixed classes: random). */
static double perturbed_value(int r, int j, int cls)
{
    const double v = param_get(&g_defaults, r, j);
    if ((sg_param_table[r].kind == SG_PARAM_INT)) {
        switch (cls) {
        case 0: return (double)INT_MIN;
        case 1: return 0.0;
        case 2: return -1.0;
        case 3: return (double)INT_MAX;
        case 4: return -1073741824.0;
        case 5: return 1073741824.0;
        case 6: return v < (double)INT_MAX ? v + 1.0 : v;
        case 7: return v > (double)INT_MIN ? v - 1.0 : v;
        default: return (double)(below(2 * (long)fabs(v) + 5) - 2);
        }
    }
    switch (cls) {
    case 0: return NAN;
    case 1: return 0.0;
    case 2: return INFINITY;
    case 3: return -INFINITY;
    case 4: return v != 0.0 ? -fabs(v) : -1.0;
    case 5: return 1e30;
    case 6: return DBL_MAX;
    case 7: return -1e30;
    case 8: return ldexp(1.0, -1074);
    case 9: return -v;
    default: return v * pow10u(-3.0, 3.0);
    }
}

static void gen_perturb(fz_perturb_t *pt)
{
    int r, n;
    if (g_nint_rows > 0 && unif() < 0.4) { /* counts, sizes and switches are the riskier entries */
        r = g_int_rows[below(g_nint_rows)];
    } else {
        r = g_ctrl_rows[below(g_nctrl_rows)];
    }
    n = (sg_param_table[r].kind == SG_PARAM_INT) ? FZ_INT_CLASSES : FZ_REAL_CLASSES;
    pt->row = r;
    pt->elem = (int)below(sg_param_table[r].size);
    pt->value = perturbed_value(r, pt->elem, (int)below(n + 1));
}

/* The boundary sweep: every controller row with every fixed value class, one at a time, class by class
 * (the most extreme values of all rows first), the integer rows before the real ones.  Item i -> row and
 * class; returns 0 past the end. */
static int sweep_item(long i, int *row, int *cls)
{
    const long nreal = g_nctrl_rows - g_nint_rows;
    if (i < 0) return 0;
    if (g_nint_rows > 0 && i < (long)g_nint_rows * FZ_INT_CLASSES) {
        *row = g_int_rows[i % g_nint_rows];
        *cls = (int)(i / g_nint_rows);
        return 1;
    }
    i -= (long)g_nint_rows * FZ_INT_CLASSES;
    if (nreal > 0 && i < nreal * FZ_REAL_CLASSES) {
        *row = g_real_rows[i % nreal];
        *cls = (int)(i / nreal);
        return 1;
    }
    return 0;
}

/* ------------------------------------------------------------------ cases */
static int case_push(fz_case_t *c, long step, int target, int op, int entry, double value)
{
    fz_fault_t *f;
    if (c->nfaults == c->cap) {
        long cap = c->cap ? 2 * c->cap : 64;
        fz_fault_t *nf = (fz_fault_t *)realloc(c->faults, (size_t)cap * sizeof(fz_fault_t));
        if (!nf) return fail("out of memory for faults", 0);
        c->faults = nf;
        c->cap = cap;
    }
    f = &c->faults[c->nfaults++];
    f->step = step;
    f->target = target;
    f->op = op;
    f->entry = entry;
    f->value = value;
    return 0;
}

static void case_clear(fz_case_t *c)
{
    free(c->faults);
    memset(c, 0, sizeof(*c));
}

/* Episode `episode` of seed `seed`: a pure function of both (and of the scenario's parameters).  Even
 * episodes walk the boundary sweep (one perturbed entry, then FZ_SWEEP_LEN closed-loop steps with small
 * measurement noise and no faults) until it is done; the others, and all after it, are random. */
#define FZ_SWEEP_LEN 100

static int gen_case(fz_case_t *c, unsigned long long seed, long episode, long max_len)
{
    static const double rates[] = {0.0, 0.002, 0.02, 0.1, 0.5};
    long k, jumps[3];
    int t, i, njumps = 0, row, cls;
    double rate;
    case_clear(c);
    g_rng = seed ^ (0xD1B54A32D192ED03ULL * (unsigned long long)(episode + 1));
    (void)sg_splitmix64(&g_rng);
    c->seed = seed;
    c->episode = episode;
    c->noise_seed = rnd();
    if (episode % 2 == 0 && sweep_item(episode / 2, &row, &cls)) {
        c->length = max_len < FZ_SWEEP_LEN ? max_len : FZ_SWEEP_LEN;
        c->noise = pow10u(-3.3, -2.0); /* excites learning (history stacks, replay buffers) */
        c->ntrials = 1;
        c->nperturb[0] = 1;
        c->perturb[0][0].row = row;
        c->perturb[0][0].elem = (int)below(sg_param_table[row].size);
        c->perturb[0][0].value = perturbed_value(row, c->perturb[0][0].elem, cls);
        c->use_accepted = 1;
        return 0;
    }
    c->length = (long)pow((double)max_len, unif()); /* log-uniform in [1, max_len] */
    if (c->length < 1) c->length = 1;
    if (c->length > max_len) c->length = max_len;
    c->ntrials = unif() < 0.35 ? 0 : 1 + (int)below(FZ_MAX_TRIALS);
    for (t = 0; t < c->ntrials; ++t) {
        const double u = unif();
        c->nperturb[t] = u < 0.6 ? 1 : u < 0.85 ? 2 : 3;
        for (i = 0; i < c->nperturb[t]; ++i) gen_perturb(&c->perturb[t][i]);
    }
    c->use_accepted = c->ntrials > 0 && unif() < 0.6;
    c->noise = unif() < 0.6 ? pow10u(-7.0, -2.0) : 0.0;
    rate = rates[below(5)];
    if (unif() < 0.3) {
        njumps = 1 + (int)below(3);
        for (i = 0; i < njumps; ++i) jumps[i] = below(c->length);
    }
    for (k = 0; k < c->length; ++k) {
        for (i = 0; i < njumps; ++i) {
            if (jumps[i] == k && case_push(c, k, FZ_REF, FZ_JUMP, (int)below(SG_NREF), sgn() * pow10u(-3.0, 1.0)))
                return 2;
        }
        if (rate > 0.0 && unif() < rate) {
            const int n = 1 + (int)below(2);
            for (i = 0; i < n; ++i) {
                const long e = below(SG_NMEAS + SG_NREF);
                const int target = e < SG_NMEAS ? FZ_MEAS : FZ_REF;
                const int entry = (int)(target == FZ_MEAS ? e : e - SG_NMEAS);
                const int rc = unif() < 0.6 ? case_push(c, k, target, FZ_SET, entry, hostile_value())
                                            : case_push(c, k, target, FZ_ADD, entry, sgn() * pow10u(-6.0, 1.0));
                if (rc) return 2;
            }
        }
    }
    return 0;
}

static void print_value(FILE *fh, int integer, double v)
{
    if (integer) fprintf(fh, " %d", (int)v);
    else fprintf(fh, " %a", v);
}

static void print_case(FILE *fh, const fz_case_t *c)
{
    long i;
    int t, j;
    fprintf(fh, "case-begin\nseed %llu\nepisode %ld\nlength %ld\nepisode_params %s\n", c->seed, c->episode,
            c->length, c->use_accepted ? "last-accepted" : "scenario");
    if (c->noise > 0.0) fprintf(fh, "noise %a %llu\n", c->noise, c->noise_seed);
    for (t = 0; t < c->ntrials; ++t) {
        fprintf(fh, "trial\n");
        for (j = 0; j < c->nperturb[t]; ++j) {
            const fz_perturb_t *pt = &c->perturb[t][j];
            fprintf(fh, "perturb %d %s %d", pt->row, sg_param_table[pt->row].name, pt->elem);
            print_value(fh, (sg_param_table[pt->row].kind == SG_PARAM_INT), pt->value);
            fputc('\n', fh);
        }
    }
    for (i = 0; i < c->nfaults; ++i) {
        const fz_fault_t *f = &c->faults[i];
        fprintf(fh, "fault %ld %s %s %d %a\n", f->step, fz_target_names[f->target], fz_op_names[f->op], f->entry,
                f->value);
    }
    fprintf(fh, "case-end\n");
}

/* ------------------------------------------------------------------ reporting */
static void print_vector(const char *label, const double *v, int n)
{
    int i;
    printf("%s", label);
    for (i = 0; i < n; ++i) printf(" %a", v[i]);
    putchar('\n');
}

static void print_init_params(void)
{
    int i, j;
    for (i = 0; i < SG_NPARAM_ENTRIES; ++i) {
        if (!is_ctrl_row(i)) continue;
        printf("init %s", sg_param_table[i].name);
        for (j = 0; j < sg_param_table[i].size; ++j) print_value(stdout, (sg_param_table[i].kind == SG_PARAM_INT), param_get(&g_params, i, j));
        putchar('\n');
    }
}

static const char *status_name(int st)
{
    return (st >= 0 && st < SG_NSTATUS) ? sg_status_names[st] : "unknown";
}

/* The violation block: what failed, the case to replay, the call's parameters and vectors. */
static void report(const char *kind, int st, const char *detail, const double *cmd_prev, const double *cmd)
{
    ++g_violations;
    printf("violation kind=%s status=%d status_name=%s episode=%ld step=%ld trial=%d phase=%s steps=%ld episodes=%ld "
           "init_trials=%ld\n", kind, st, status_name(st), g_case ? g_case->episode : -1L,
           g_phase == PH_STEP ? g_step : -1L, g_trial, g_phase == PH_INIT ? "init" : g_phase == PH_STEP ? "step" : "idle",
           g_steps, g_episodes, g_init_trials);
    printf("detail %s\n", detail);
    if (g_case) print_case(stdout, g_case);
    print_init_params();
    if (g_phase == PH_STEP && g_meas && g_ref) {
        print_vector("meas", g_meas, SG_NMEAS);
        print_vector("ref", g_ref, SG_NREF);
    }
    if (cmd_prev) print_vector("cmd_previous", cmd_prev, SG_NU);
    if (cmd) print_vector("cmd_returned", cmd, SG_NU);
    printf("violation-end\n");
    fflush(stdout);
}

/* ------------------------------------------------------------------ checked calls */
static void snapshot(void)
{
    const unsigned char *s = (const unsigned char *)&g_ctrl;
    memcpy(g_snap, s, SG_CTRL_WORK_OFFSET);
    memcpy(g_snap + FZ_WORK_END, s + FZ_WORK_END, sizeof(g_ctrl) - FZ_WORK_END);
}

/* First byte of the state outside work that differs from the snapshot, or -1. */
static long state_diff(void)
{
    const unsigned char *s = (const unsigned char *)&g_ctrl;
    size_t i;
    if (!memcmp(s, g_snap, SG_CTRL_WORK_OFFSET) &&
        !memcmp(s + FZ_WORK_END, g_snap + FZ_WORK_END, sizeof(g_ctrl) - FZ_WORK_END)) {
        return -1;
    }
    for (i = 0; i < sizeof(g_ctrl); ++i) {
        if (i == SG_CTRL_WORK_OFFSET) i = FZ_WORK_END;
        if (i < sizeof(g_ctrl) && s[i] != g_snap[i]) return (long)i;
    }
    return -1;
}

/* init with g_params: 1 (after a report) if it returned neither ok nor bad_params. */
static int checked_init(int *st)
{
    char detail[128];
    g_phase = PH_INIT;
    if (g_trace) {
        printf("trace init trial=%d\n", g_trial);
        print_init_params();
        fflush(stdout);
    }
    *st = sg_ctrl_init(&g_params, &g_ctrl);
    if (*st != 0 && *st != g_status_bad_params) {
        snprintf(detail, sizeof(detail), "init returned %d (%s); only ok or bad_params are allowed", *st, status_name(*st));
        report("init_status", *st, detail, 0, 0);
        return 1;
    }
    g_phase = PH_IDLE;
    return 0;
}

/* One step on (meas, ref) -> cmd, checked; prev/have_prev: the last command returned (the held one).
 * Returns 1 after a report. */
static int checked_step(const double *meas, const double *ref, double *cmd, double *prev, int *have_prev,
                        int expect_not_init)
{
    static const unsigned char poison[8] = {0x01, 0x00, 0xef, 0xbe, 0xad, 0xde, 0xf8, 0x7f}; /* a NaN */
    char detail[256];
    int st, i;
    long off;
    for (i = 0; i < SG_NU; ++i) memcpy(&cmd[i], poison, sizeof(double));
    snapshot();
    g_meas = meas;
    g_ref = ref;
    g_phase = PH_STEP;
    if (g_trace) {
        printf("trace step %ld trial=%d\n", g_step, g_trial);
        print_vector("meas", meas, SG_NMEAS);
        print_vector("ref", ref, SG_NREF);
        fflush(stdout);
    }
    st = sg_ctrl_step(&g_params, &g_ctrl, meas, ref, cmd);
    ++g_steps;
    if (st < 0 || st >= SG_NSTATUS) {
        snprintf(detail, sizeof(detail), "step returned %d, not a status code", st);
        report("unknown_status", st, detail, 0, cmd);
        return 1;
    }
    if (expect_not_init && st != g_status_not_init) {
        snprintf(detail, sizeof(detail), "step after a failed init returned %d (%s), not not_initialised", st,
                 status_name(st));
        report("not_initialised", st, detail, 0, cmd);
        return 1;
    }
    if (!expect_not_init && st == g_status_not_init) {
        report("unexpected_status", st, "step after a successful init returned not_initialised", 0, cmd);
        return 1;
    }
    if (st == 0 || st >= SG_STATUS_ADVISORY_MIN) {
        for (i = 0; i < SG_NU; ++i) {
            if (!fz_finite(cmd[i])) {
                snprintf(detail, sizeof(detail), "status %s with cmd[%d] = %a", status_name(st), i, cmd[i]);
                report("nonfinite_command", st, detail, 0, cmd);
                return 1;
            }
        }
    } else {
        if (*have_prev && memcmp(cmd, prev, sizeof(double) * SG_NU) != 0) {
            for (i = 0; i < SG_NU && !memcmp(&cmd[i], &prev[i], sizeof(double)); ++i) {
            }
            snprintf(detail, sizeof(detail), "status %s: cmd[%d] = %a, the previous command was %a", status_name(st),
                     i, cmd[i], prev[i]);
            report("held_command", st, detail, prev, cmd);
            return 1;
        }
        for (i = 0; i < SG_NU; ++i) {
            if (!fz_finite(cmd[i])) {
                snprintf(detail, sizeof(detail), "status %s: held cmd[%d] = %a is not finite (or not written)",
                         status_name(st), i, cmd[i]);
                report("nonfinite_held_command", st, detail, *have_prev ? prev : 0, cmd);
                return 1;
            }
        }
        off = state_diff();
        if (off >= 0) {
            snprintf(detail, sizeof(detail), "status %s: state byte %ld of %lu changed (work is bytes %lu..%lu)",
                     status_name(st), off, (unsigned long)sizeof(g_ctrl), (unsigned long)SG_CTRL_WORK_OFFSET,
                     (unsigned long)FZ_WORK_END - 1);
            report("state_changed", st, detail, 0, 0);
            return 1;
        }
    }
    memcpy(prev, cmd, sizeof(double) * SG_NU);
    *have_prev = 1;
    g_phase = PH_IDLE;
    return 0;
}

static int all_finite(const double *v, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        if (!fz_finite(v[i])) return 0;
    }
    return 1;
}

/* ------------------------------------------------------------------ episodes */
static void apply_trial(const fz_case_t *c, int t)
{
    int j;
    g_params = g_defaults;
    for (j = 0; j < c->nperturb[t]; ++j) {
        param_set(&g_params, c->perturb[t][j].row, c->perturb[t][j].elem, c->perturb[t][j].value);
    }
}

/* Steps after a rejected init: inputs of the scenario at t = 0. */
static int not_init_steps(long budget)
{
    double x[SG_NX], u[SG_NU], ref[SG_NREF], meas[SG_NMEAS], noise[SG_NW + 1], prev[SG_NU];
    sg_scen_work_t sw;
    unsigned long long rng = sg_noise_seed(&g_params);
    int j, have_prev = 0;
    memset(&sw, 0, sizeof(sw));
    memset(u, 0, sizeof(u));
    memset(noise, 0, sizeof(noise));
    sg_initial_state(&g_params, x);
    for (j = 0; j < FZ_NOT_INIT_STEPS && g_steps < budget; ++j) {
        g_step = j;
        if (sg_sample_inputs(&g_params, &sw, 0.0, x, u, &rng, noise, ref, meas) != 0) break;
        if (checked_step(meas, ref, u, prev, &have_prev, 1)) return 1;
    }
    return 0;
}

/* Run case c (stops at the first violation: returns 1) while g_steps < budget. */
static int run_case(const fz_case_t *c, long budget)
{
    sg_params_t accepted;
    double x[SG_NX], u[SG_NU], prev[SG_NU], ref[SG_NREF], meas[SG_NMEAS], noise[SG_NW + 1], offset[SG_NREF];
    int applied[SG_NEVENTS + 1];
    sg_plant_work_t pw;
    sg_scen_work_t sw;
    unsigned long long rng, nrng;
    long k, fi = 0;
    int t, st, have_accepted = 0, have_prev = 0, i, nsub = g_defaults.scen.substeps;
    const double h = g_defaults.scen.control_period;

    g_case = c;
    ++g_episodes;
    for (t = 0; t < c->ntrials; ++t) {
        g_trial = t;
        apply_trial(c, t);
        ++g_init_trials;
        if (checked_init(&st)) return 1;
        if (st == 0) {
            accepted = g_params;
            have_accepted = 1;
        } else if (not_init_steps(budget)) {
            return 1;
        }
    }
    g_trial = -1;
    g_params = (c->use_accepted && have_accepted) ? accepted : g_defaults;
    if (checked_init(&st)) return 1;
    if (st != 0) return not_init_steps(budget);

    memset(&sw, 0, sizeof(sw));
    memset(&pw, 0, sizeof(pw));
    memset(u, 0, sizeof(u));
    memset(noise, 0, sizeof(noise));
    memset(offset, 0, sizeof(offset));
    memset(applied, 0, sizeof(applied));
    rng = sg_noise_seed(&g_params);
    nrng = c->noise_seed;
    sg_initial_state(&g_params, x);
    for (k = 0; k < c->length && g_steps < budget; ++k) {
        const double tk = (double)k * h;
        int rc = 0;
        g_step = k;
        sg_apply_events(&g_params, tk, applied);
        if (sg_sample_inputs(&g_params, &sw, tk, x, u, &rng, noise, ref, meas) != 0) break;
        for (i = 0; c->noise > 0.0 && i < SG_NMEAS; ++i) meas[i] += c->noise * sg_noise_normal(&nrng);
        for (; fi < c->nfaults && c->faults[fi].step <= k; ++fi) {
            const fz_fault_t *f = &c->faults[fi];
            double *v = f->target == FZ_MEAS ? &meas[f->entry] : &ref[f->entry];
            if (f->step < k) continue;
            if (f->op == FZ_SET) *v = f->value;
            else if (f->op == FZ_ADD) *v += f->value;
            else offset[f->entry] += f->value;
        }
        for (i = 0; i < SG_NREF; ++i) ref[i] += offset[i];
        if (checked_step(meas, ref, u, prev, &have_prev, 0)) return 1;
        for (i = 0; i < nsub; ++i) rc |= rk4(&g_params, &pw, x, u, h / nsub);
        if (rc != 0 || !all_finite(x, SG_NX)) break; /* the plant is lost: next episode */
    }
    g_phase = PH_IDLE;
    return 0;
}

/* ------------------------------------------------------------------ main */
static int setup(const char *params_path)
{
    int i, rc;
    memset(&g_defaults, 0, sizeof(g_defaults));
    if ((rc = read_params(params_path, &g_defaults)) != 0) return rc;
    if (!(g_defaults.scen.control_period > 0.0) || g_defaults.scen.substeps < 1) {
        return fail("invalid control_period or substeps", 0);
    }
    for (i = 0; i < SG_NSTATUS; ++i) {
        if (!strcmp(sg_status_names[i], "not_initialised")) g_status_not_init = i;
        if (!strcmp(sg_status_names[i], "bad_params")) g_status_bad_params = i;
    }
    if (g_status_not_init < 0 || g_status_bad_params < 0) return fail("status table lacks not_initialised / bad_params", 0);
    for (i = 0; i < SG_NPARAM_ENTRIES; ++i) {
        if (!is_ctrl_row(i)) continue;
        if ((sg_param_table[i].kind == SG_PARAM_INT)) g_int_rows[g_nint_rows++] = i;
        else g_real_rows[g_nctrl_rows - g_nint_rows] = i;
        g_ctrl_rows[g_nctrl_rows++] = i;
    }
    if (g_nctrl_rows == 0) return fail("no controller parameters in the binding", 0);
    g_snap = (unsigned char *)calloc(1, sizeof(sg_ctrl_state_t));
    if (!g_snap) return fail("out of memory for the state snapshot", 0);
    return 0;
}

#ifdef SG_LIBFUZZER
/* libFuzzer entry (clang -fsanitize=fuzzer,address,undefined -DSG_LIBFUZZER ...): the input bytes drive
 * the case generator; a contract violation aborts (libFuzzer keeps the input).  SG_FUZZ_PARAMS names the
 * parameter file. */
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static int ready = 0;
    static fz_case_t c;
    long nsweep;
    if (!ready) {
        const char *path = getenv("SG_FUZZ_PARAMS");
        if (!path || setup(path) != 0) abort();
        (void)now_ns; /* the clock serves the standalone driver's --seconds */
        ready = 1;
    }
    nsweep = (long)g_nint_rows * FZ_INT_CLASSES + (long)(g_nctrl_rows - g_nint_rows) * FZ_REAL_CLASSES;
    g_data = data;
    g_data_len = size;
    /* the first draw picks the episode: even ones below 2 x the sweep's length are its items */
    if (gen_case(&c, 0ULL, (long)(rnd() % (unsigned long long)(2L * nsweep + 2L)), 400L) != 0) abort();
    if (run_case(&c, LONG_MAX)) abort();
    return 0;
}
#else
static int parse_word(const char *w, const char *const *names, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        if (!strcmp(w, names[i])) return i;
    }
    return -1;
}

/* A case as print_case writes it (comments '#' and blank lines skipped). */
static int read_case(const char *path, fz_case_t *c)
{
    FILE *fh = fopen(path, "r");
    char line[4096], w1[64], w2[64], w3[64], num[128];
    long lineno = 0, last_step = 0;
    int framed = 0, inside = 0; /* a file with "case-begin" (a reproducer) is read only inside the frame */
    case_clear(c);
    c->length = 1;
    if (!fh) return fail("cannot open case file", path);
    while (fgets(line, sizeof(line), fh)) {
        if (!strncmp(line, "case-begin", 10)) framed = 1;
    }
    rewind(fh);
    while (fgets(line, sizeof(line), fh)) {
        long step;
        int row, elem, entry, n = -1;
        ++lineno;
        if (sscanf(line, "%63s", w1) != 1 || w1[0] == '#') continue;
        if (!strcmp(w1, "case-begin") || !strcmp(w1, "case-end")) {
            inside = !strcmp(w1, "case-begin");
            continue;
        }
        if (framed && !inside) continue;
        if (!strcmp(w1, "seed")) {
            n = sscanf(line, "%*s %llu", &c->seed) == 1;
        } else if (!strcmp(w1, "episode")) {
            n = sscanf(line, "%*s %ld", &c->episode) == 1;
        } else if (!strcmp(w1, "length")) {
            n = sscanf(line, "%*s %ld", &c->length) == 1 && c->length >= 0;
        } else if (!strcmp(w1, "episode_params")) {
            n = sscanf(line, "%*s %63s", w2) == 1 && (!strcmp(w2, "last-accepted") || !strcmp(w2, "scenario"));
            c->use_accepted = n && !strcmp(w2, "last-accepted");
        } else if (!strcmp(w1, "noise")) {
            n = sscanf(line, "%*s %127s %llu", num, &c->noise_seed) == 2;
            c->noise = strtod(num, 0);
            n = n && c->noise >= 0.0;
        } else if (!strcmp(w1, "trial")) {
            n = c->ntrials < FZ_MAX_TRIALS;
            if (n) c->nperturb[c->ntrials++] = 0;
        } else if (!strcmp(w1, "perturb")) {
            n = c->ntrials > 0 && sscanf(line, "%*s %d %63s %d %127s", &row, w2, &elem, num) == 4 && row >= 0 &&
                row < SG_NPARAM_ENTRIES && is_ctrl_row(row) && !strcmp(sg_param_table[row].name, w2) && elem >= 0 &&
                elem < sg_param_table[row].size && c->nperturb[c->ntrials - 1] < FZ_MAX_PERTURB;
            if (n) {
                fz_perturb_t *pt = &c->perturb[c->ntrials - 1][c->nperturb[c->ntrials - 1]++];
                pt->row = row;
                pt->elem = elem;
                pt->value = strtod(num, 0);
            }
        } else if (!strcmp(w1, "fault")) {
            int target, op;
            n = sscanf(line, "%*s %ld %63s %63s %d %127s", &step, w2, w3, &entry, num) == 5 && step >= last_step;
            target = parse_word(w2, fz_target_names, 2);
            op = parse_word(w3, fz_op_names, 3);
            n = n && target >= 0 && op >= 0 && entry >= 0 && entry < (target == FZ_MEAS ? SG_NMEAS : SG_NREF) &&
                (op != FZ_JUMP || target == FZ_REF);
            if (n) {
                last_step = step;
                if (case_push(c, step, target, op, entry, strtod(num, 0))) {
                    fclose(fh);
                    return 2;
                }
            }
        }
        if (n != 1) {
            char where[4200];
            snprintf(where, sizeof(where), "%s line %ld: %s", path, lineno, line);
            where[strcspn(where, "\n")] = 0;
            fclose(fh);
            return fail(n < 0 ? "unknown line in case file" : "invalid line in case file", where);
        }
    }
    fclose(fh);
    return 0;
}

static int parse_long(const char *s, long *v, long lo)
{
    char *end;
    errno = 0;
    *v = strtol(s, &end, 10);
    return *s && !*end && errno == 0 && *v >= lo;
}

static void print_summary(long next_episode, double seconds)
{
    printf("summary steps=%ld episodes=%ld init_trials=%ld violations=%ld next_episode=%ld seconds=%.3f\n", g_steps,
           g_episodes, g_init_trials, g_violations, next_episode, seconds);
    fflush(stdout);
}

int main(int argc, char **argv)
{
    const char *params_path = 0, *replay_path = 0;
    unsigned long long seed = 0;
    long steps = 10000, first = 0, max_len = 1000, max_viol = 1, print_episode = -1, watchdog = 60, e, v;
    double seconds = 0.0;
    int64_t t0;
    fz_case_t c;
    int i, rc;

    for (i = 1; i < argc; ++i) {
        const char *a = argv[i], *val = i + 1 < argc ? argv[i + 1] : 0;
        int ok = val != 0;
        if (!strcmp(a, "--trace")) {
            g_trace = 1;
            continue;
        }
        if (!strcmp(a, "--params") && ok) params_path = val;
        else if (!strcmp(a, "--replay") && ok) replay_path = val;
        else if (!strcmp(a, "--seed") && ok && parse_long(val, &v, 0)) seed = (unsigned long long)v;
        else if (!strcmp(a, "--first-episode") && ok && parse_long(val, &v, 0)) first = v;
        else if (!strcmp(a, "--print-case") && ok && parse_long(val, &v, 0)) print_episode = v;
        else if (!strcmp(a, "--steps") && ok && parse_long(val, &v, 1)) steps = v;
        else if (!strcmp(a, "--max-len") && ok && parse_long(val, &v, 1)) max_len = v;
        else if (!strcmp(a, "--max-violations") && ok && parse_long(val, &v, 1)) max_viol = v;
        else if (!strcmp(a, "--episode-seconds") && ok && parse_long(val, &v, 1)) watchdog = v;
        else if (!strcmp(a, "--seconds") && ok) seconds = strtod(val, 0);
        else return fail("usage: fuzz --params FILE [--seed K] [--first-episode E] [--steps N] [--seconds S] "
                         "[--max-len L] [--max-violations V] [--episode-seconds W] | --replay CASE [--trace] | --print-case E; "
                         "unexpected", a);
        ++i;
    }
    if (!params_path) return fail("usage: fuzz --params FILE ...: --params is required", 0);
    if ((rc = setup(params_path)) != 0) return rc;
    memset(&c, 0, sizeof(c));
    t0 = now_ns();
    if (print_episode >= 0) {
        rc = gen_case(&c, seed, print_episode, max_len);
        if (rc == 0) print_case(stdout, &c);
    } else if (replay_path) {
        if ((rc = read_case(replay_path, &c)) != 0) return rc;
        alarm((unsigned)watchdog);
        run_case(&c, LONG_MAX);
        print_summary(c.episode + 1, (double)(now_ns() - t0) * 1e-9);
    } else {
        for (e = first; g_steps < steps && g_violations < max_viol; ++e) {
            if (seconds > 0.0 && (double)(now_ns() - t0) * 1e-9 >= seconds) break;
            if (gen_case(&c, seed, e, max_len) != 0) return 2;
            printf("episode %ld steps=%ld episodes=%ld init_trials=%ld\n", e, g_steps, g_episodes, g_init_trials);
            fflush(stdout);
            alarm((unsigned)watchdog); /* an episode that hangs is ended by SIGALRM */
            run_case(&c, steps);
        }
        print_summary(e, (double)(now_ns() - t0) * 1e-9);
    }
    case_clear(&c);
    free(g_snap);
    return rc != 0 ? rc : g_violations > 0 ? 1 : 0;
}
#endif
