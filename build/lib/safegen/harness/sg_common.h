/* sg_common.h -- what the closed-loop programs of safegen share (the harness sg_harness.c and the
 * fuzz driver sg_fuzz.c): the clock, error messages, the parameter file, SplitMix64 and its normal
 * draws, one sample of the scenario's inputs and the RK4 plant step.
 *
 * Include after sg_harness_config.h (the model binding).  Every function is static and used by both
 * programs.  SG_PROGRAM names the program in error messages (default "harness").
 */
#ifndef SG_COMMON_H
#define SG_COMMON_H

#include <errno.h>
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#ifndef SG_PROGRAM
#define SG_PROGRAM "harness"
#endif

static int64_t now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + (int64_t)ts.tv_nsec;
}

/* v as a float, +-HUGE_VALF beyond float's range (a plain conversion out of range is undefined behaviour,
 * C99 6.3.1.5); NaN stays NaN.  The same rule as the single-precision binding's sg_to_float. */
static float sg_float_saturated(double v)
{
    return v > (double)FLT_MAX ? HUGE_VALF : (v < -(double)FLT_MAX ? -HUGE_VALF : (float)v);
}

/* Store v into entry j of row e (an int by truncation; a float saturated at +-HUGE_VALF outside float's
 * range, where a plain conversion would be undefined). */
static void sg_param_store(sg_params_t *params, const sg_param_entry_t *e, int j, double v)
{
    char *at = (char *)params + e->offset;
    switch (e->kind) {
    case SG_PARAM_INT: ((int *)at)[j] = (int)v; break;
    case SG_PARAM_FLOAT: ((float *)at)[j] = sg_float_saturated(v); break;
    default: ((double *)at)[j] = v; break;
    }
}

static int fail(const char *msg, const char *arg)
{
    fprintf(stderr, SG_PROGRAM " (%s): %s%s%s\n", SG_MODEL_NAME, msg, arg ? ": " : "", arg ? arg : "");
    return 2;
}

/* Parameter file: lines "name v1 v2 ..." (every parameter of the model; written by `safegen run`),
 * stored through sg_param_table into *params.  Returns 0, or 2 after a message. */
static int read_params(const char *path, sg_params_t *params)
{
    FILE *fh = fopen(path, "r");
    char line[65536];
    int seen[SG_NPARAM_ENTRIES];
    int i;
    memset(seen, 0, sizeof(seen));
    if (!fh) {
        return fail("cannot open parameter file", path);
    }
    while (fgets(line, sizeof(line), fh)) {
        char *tok = strtok(line, " \t\r\n");
        int matched = 0;
        if (!tok || tok[0] == '#') {
            continue;
        }
        for (i = 0; i < SG_NPARAM_ENTRIES; ++i) {
            const sg_param_entry_t *e = &sg_param_table[i];
            char *rest;
            int j;
            if (strcmp(e->name, tok) != 0) {
                continue;
            }
            matched = 1;
            rest = tok + strlen(tok) + 1;
            for (j = 0; j < e->size; ++j) {
                char *end;
                double v;
                while (*rest == ' ' || *rest == '\t') {
                    ++rest;
                }
                errno = 0;
                v = strtod(rest, &end);
                if (end == rest || errno != 0) {
                    fclose(fh);
                    return fail("bad or missing value for parameter", e->name);
                }
                rest = end;
                sg_param_store(params, e, j, v);
            }
            seen[i] = 1;
        }
        if (!matched) {
            fclose(fh);
            return fail("unknown parameter in parameter file", tok);
        }
    }
    fclose(fh);
    for (i = 0; i < SG_NPARAM_ENTRIES; ++i) {
        if (!seen[i]) {
            return fail("parameter missing from parameter file", sg_param_table[i].name);
        }
    }
    return 0;
}

/* SplitMix64: the next 64-bit output of the generator with state *s. */
static unsigned long long sg_splitmix64(unsigned long long *s)
{
    unsigned long long z = (*s += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

/* Sensor noise: SplitMix64 uniforms + Box-Muller (cosine branch); the Python twin is
 * codegen/noise.py (same bits: both call the C library's log, cos and sqrt). */
static double sg_noise_uniform53(unsigned long long *s, int open_at_zero)
{
    const unsigned long long z = sg_splitmix64(s);
    return (double)((z >> 11) + (open_at_zero ? 1ULL : 0ULL)) * (1.0 / 9007199254740992.0);
}

static double sg_noise_normal(unsigned long long *s)
{
    const double u1 = sg_noise_uniform53(s, 1);
    const double u2 = sg_noise_uniform53(s, 0);
    return sqrt(-2.0 * log(u1)) * cos(6.283185307179586 * u2);
}

/* The controller's inputs at t_k: reference r_k = [y_d, y_d', ...](t) and measurement y_k (through
 * the sensor with SG_NW fresh standard normals from *rng, or the state), u the command held over the
 * last period.  Returns 0, 1 if the reference failed, 2 if the sensor failed. */
static int sg_sample_inputs(const sg_params_t *p, sg_scen_work_t *sw, double t, const double *x, const double *u,
                            unsigned long long *rng, double *noise, double *ref, double *meas)
{
    int i;
    if (sg_reference(p, sw, t, ref) != 0) {
        return 1;
    }
    for (i = 0; i < SG_NW; ++i) {
        noise[i] = sg_noise_normal(rng);
    }
    return sg_sense(p, sw, t, x, u, noise, meas) != 0 ? 2 : 0;
}

/* One RK4 step of the plant; returns non-zero on a non-finite derivative. */
static int rk4(const sg_params_t *p, sg_plant_work_t *w, double *x, const double *u, double h)
{
    double k1[SG_NX], k2[SG_NX], k3[SG_NX], k4[SG_NX], xt[SG_NX];
    int i, rc = 0;
    rc |= sg_plant_deriv(p, w, x, u, k1);
    for (i = 0; i < SG_NX; ++i) xt[i] = x[i] + 0.5 * h * k1[i];
    rc |= sg_plant_deriv(p, w, xt, u, k2);
    for (i = 0; i < SG_NX; ++i) xt[i] = x[i] + 0.5 * h * k2[i];
    rc |= sg_plant_deriv(p, w, xt, u, k3);
    for (i = 0; i < SG_NX; ++i) xt[i] = x[i] + h * k3[i];
    rc |= sg_plant_deriv(p, w, xt, u, k4);
    for (i = 0; i < SG_NX; ++i) x[i] = x[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    return rc;
}

#endif /* SG_COMMON_H */
