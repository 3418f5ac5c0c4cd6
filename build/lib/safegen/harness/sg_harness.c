/* sg_harness.c -- safegen's fixed-step closed-loop runner (generic over models).
 *
 * Compiled per model together with generated/<model>/ (its Makefile does it); the model is bound
 * through sg_harness_config.h.  The simulator owns time.  Step k, t_k = k h:
 *   1. apply due scenario events (plant parameter changes);
 *   2. reference r_k = [y_d, y_d', ...](t_k); measurement y_k = x(t_k), or with a sensor
 *      y_k = y(t_k, x(t_k), u_(k-1), p, sp, w_k), w_k seeded standard normals (sg_noise_normal);
 *   3. status = controller step(y_k, r_k) -> u_k (timed); a non-zero status ends the run, except an
 *      advisory one (>= SG_STATUS_ADVISORY_MIN: a valid new command, e.g. braking), which is counted;
 *   4. scenario signals at (t_k, x_k, r_k) -> monitors, CSV row every log_every samples and the last;
 *   5. plant integrated over [t_k, t_k + h] with u_k held: `substeps` classical RK4 steps; after
 *      each, monitors declared fine are checked at (t, x, r(t)) of that sub-step.
 * This is exactly the loop of codegen/simulate.py (the Python reference).
 *
 * Usage: harness --params FILE --out DIR [--times FILE] [--remote PATH [--remote-real 4|8]
 *                [--remote-timeout MS] [--remote-corrupt K]]
 *   FILE   lines "name v1 v2 ..." (every parameter of the model; written by `safegen run`)
 *   DIR    receives trajectory.csv and harness_summary.json (written to temp names, then renamed)
 *   --times FILE  raw per-step controller times (int64 ns, binary) for `safegen bench`
 *   --remote PATH  processor-in-the-loop (`safegen pil`, docs/pil.md): the controller runs on the firmware
 *          behind PATH (a Unix socket or a serial device); each step exchanges one STEP frame instead of
 *          calling the local controller.  --remote-real is the controller's real size (4: single precision),
 *          --remote-timeout the time a reply may take (ms), --remote-corrupt K (tests) flips a bit of the
 *          K-th STEP request.  DIR also receives pil_steps.csv (per step: status, instructions, counter
 *          ticks, stack high-water mark); any protocol failure ends the run with exit status 3.
 * The harness may use stdio and the heap; the controller and plant code it drives use neither.
 * What the fuzz driver (sg_fuzz.c) uses as well -- parameter file, noise, RK4 -- is in sg_common.h.
 */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "sg_harness_config.h"
#include "sg_common.h"
#include "sg_remote.h"


static sg_params_t g_params;       /* harness-side world: parameters (events mutate plant params) */
static sg_ctrl_state_t g_ctrl;     /* controller state (large: kept out of the stack) */
static sg_remote_t g_remote;       /* the remote controller (--remote) and its frame buffers */

/* Check monitor i at signal vector sig: returns 1 if outside its box; records |s|, min, max. */
static int check_monitor(int i, const double *sig, double mon_max[][SG_NSIG], double mon_min_s[][SG_NSIG],
                         double mon_max_s[][SG_NSIG])
{
    int bad = 0;
#if SG_NMON > 0
    int j;
    for (j = 0; j < sg_monitor_size[i]; ++j) {
        double lo, hi, v = sig[sg_monitor_offset[i] + j];
        sg_monitor_bounds(&g_params, i, j, &lo, &hi);
        if (v <= lo || v >= hi) bad = 1;
        if (fabs(v) > mon_max[i][j]) mon_max[i][j] = fabs(v);
        if (v < mon_min_s[i][j]) mon_min_s[i][j] = v;
        if (v > mon_max_s[i][j]) mon_max_s[i][j] = v;
    }
#else
    (void)i; (void)sig; (void)mon_max; (void)mon_min_s; (void)mon_max_s;
#endif
    return bad;
}

static void write_row(FILE *fh, const double *row, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        fprintf(fh, i ? ",%.17g" : "%.17g", row[i]);
    }
    fputc('\n', fh);
}

/* After a PIL failure (already reported): close the files, drop the unfinished trajectory; pil_steps.csv
 * keeps the steps that were exchanged. */
static int remote_abort(FILE *csv, const char *csv_tmp, FILE *pil_csv, int64_t *times)
{
    fclose(csv);
    (void)remove(csv_tmp);
    if (pil_csv) {
        fclose(pil_csv);
    }
    free(times);
    return SG_REMOTE_EXIT;
}

static int cmp_i64(const void *a, const void *b)
{
    int64_t x = *(const int64_t *)a, y = *(const int64_t *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv)
{
    const char *params_path = 0, *out_dir = 0, *times_path = 0, *remote_path = 0;
    char pil_path[4096];
    FILE *pil_csv = 0;
    int param_check = -1;
    char csv_tmp[4096], csv_path[4096], js_tmp[4096], js_path[4096];
    double x[SG_NX], u[SG_NU], ref[SG_NREF], sig[SG_NSIG], row[SG_NCOLS];
    long mon_count[SG_NMON + 1], mon_fine[SG_NMON + 1];
    double mon_max[SG_NMON + 1][SG_NSIG], mon_min_s[SG_NMON + 1][SG_NSIG], mon_max_s[SG_NMON + 1][SG_NSIG];
    double meas[SG_NMEAS], noise[SG_NW + 1];
    unsigned long long rng;
    int applied[SG_NEVENTS + 1];
    double u_prev[SG_NU], du_max[SG_NU], du_sq[SG_NU]; /* command increments |u_k - u_(k-1)| */
    double u_abs[SG_NU];                                /* max |u_k| */
    sg_plant_work_t pw;
    sg_scen_work_t sw;
    int64_t *times;
    long N, k, done = 0, advisory_steps = 0;
    long status_steps[SG_NSTATUS]; /* advisory steps per status code */
    int status = 0, i, j, rc, nsub, log_every;
    double h;
    const char *status_name = "ok";
    FILE *csv, *js;

    (void)j; /* used only by the monitors (SG_NMON > 0) */
    g_remote.corrupt_step = -1;
    for (i = 1; i < argc; ++i) {
        if (!strcmp(argv[i], "--params") && i + 1 < argc) params_path = argv[++i];
        else if (!strcmp(argv[i], "--out") && i + 1 < argc) out_dir = argv[++i];
        else if (!strcmp(argv[i], "--times") && i + 1 < argc) times_path = argv[++i];
        else if (!strcmp(argv[i], "--remote") && i + 1 < argc) remote_path = argv[++i];
        else if (!strcmp(argv[i], "--remote-real") && i + 1 < argc) g_remote.real_size = (unsigned)atoi(argv[++i]);
        else if (!strcmp(argv[i], "--remote-timeout") && i + 1 < argc) g_remote.timeout_ms = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--remote-corrupt") && i + 1 < argc) g_remote.corrupt_step = atol(argv[++i]);
        else return fail("usage: harness --params FILE --out DIR [--times FILE] [--remote PATH ...]; unexpected",
                         argv[i]);
    }
    if (g_remote.real_size == 0u) g_remote.real_size = (unsigned)sizeof(double);
    if (g_remote.timeout_ms <= 0) g_remote.timeout_ms = SG_REMOTE_TIMEOUT_MS;
    if (g_remote.real_size != sizeof(float) && g_remote.real_size != sizeof(double)) {
        return fail("--remote-real must be 4 or 8", 0);
    }
    if (!params_path || !out_dir) {
        return fail("usage: harness --params FILE --out DIR [--times FILE]", 0);
    }
    memset(&g_params, 0, sizeof(g_params));
    if ((rc = read_params(params_path, &g_params)) != 0) {
        return rc;
    }
    h = g_params.scen.control_period;
    nsub = g_params.scen.substeps;
    log_every = g_params.scen.log_every;
    if (!(h > 0.0) || nsub < 1 || log_every < 1 || !(g_params.scen.duration > 0.0)) {
        return fail("invalid duration, control_period, substeps or log_every", 0);
    }
    N = lround(g_params.scen.duration / h);
    times = (int64_t *)calloc((size_t)(N > 0 ? N : 1), sizeof(int64_t));
    if (!times) {
        return fail("out of memory for step times", 0);
    }
    snprintf(csv_path, sizeof(csv_path), "%s/trajectory.csv", out_dir);
    snprintf(csv_tmp, sizeof(csv_tmp), "%s/.trajectory.csv.tmp", out_dir);
    snprintf(js_path, sizeof(js_path), "%s/harness_summary.json", out_dir);
    snprintf(js_tmp, sizeof(js_tmp), "%s/.harness_summary.json.tmp", out_dir);
    csv = fopen(csv_tmp, "w");
    if (!csv) {
        free(times);
        return fail("cannot write", csv_tmp);
    }
    for (i = 0; i < SG_NCOLS; ++i) {
        fprintf(csv, i ? ",%s" : "%s", sg_columns[i]);
    }
    fputc('\n', csv);

    memset(status_steps, 0, sizeof(status_steps));
    memset(mon_count, 0, sizeof(mon_count));
    memset(mon_fine, 0, sizeof(mon_fine));
    memset(mon_max, 0, sizeof(mon_max));
    for (i = 0; i < SG_NMON + 1; ++i) {
        for (j = 0; j < SG_NSIG; ++j) {
            mon_min_s[i][j] = HUGE_VAL;
            mon_max_s[i][j] = -HUGE_VAL;
        }
    }
    memset(noise, 0, sizeof(noise));
    rng = sg_noise_seed(&g_params);
    memset(applied, 0, sizeof(applied));
    memset(&pw, 0, sizeof(pw));
    memset(&sw, 0, sizeof(sw));
#ifdef SG_SIGNAL_PARAMS
    sg_signal_params_load(&g_params, &sw); /* scenario parameters the signals use (e.g. obstacles) */
#endif
    memset(u, 0, sizeof(u));
    memset(du_max, 0, sizeof(du_max));
    memset(du_sq, 0, sizeof(du_sq));
    memset(u_abs, 0, sizeof(u_abs));
    sg_initial_state(&g_params, x);

    if (remote_path) {
        snprintf(pil_path, sizeof(pil_path), "%s/pil_steps.csv", out_dir);
        pil_csv = fopen(pil_path, "w");
        if (!pil_csv) {
            fclose(csv);
            free(times);
            return fail("cannot write", pil_path);
        }
        fprintf(pil_csv, "step,status,instructions,ticks,stack_high_water\n");
        if (sg_remote_open(&g_remote, remote_path) != 0 || sg_remote_hello(&g_remote) != 0) {
            return remote_abort(csv, csv_tmp, pil_csv, times);
        }
        status = sg_remote_init(&g_remote, &g_params.ctrl, &param_check);
        if (status < 0) {
            return remote_abort(csv, csv_tmp, pil_csv, times);
        }
    } else {
        status = sg_ctrl_init(&g_params, &g_ctrl);
    }
    for (k = 0; status == 0 && k < N; ++k) {
        const double t = (double)k * h;
        int64_t t0, t1;
        int col = 0;
        sg_apply_events(&g_params, t, applied);
        rc = sg_sample_inputs(&g_params, &sw, t, x, u, &rng, noise, ref, meas);
        if (rc != 0) {
            status_name = rc == 1 ? "reference_failed" : "sensor_failed";
            break;
        }
        t0 = now_ns();
        if (remote_path) {
            status = sg_remote_step(&g_remote, meas, ref, u);
            if (status < 0) {
                return remote_abort(csv, csv_tmp, pil_csv, times);
            }
            fprintf(pil_csv, "%ld,%d,%lu,%lu,%lu\n", k, status, (unsigned long)g_remote.instructions,
                    (unsigned long)g_remote.ticks, (unsigned long)g_remote.stack_high_water);
        } else {
            status = sg_ctrl_step(&g_params, &g_ctrl, meas, ref, u);
        }
        t1 = now_ns();
        times[k] = t1 - t0;
        if (status >= SG_STATUS_ADVISORY_MIN) {
            ++advisory_steps;
            if (status < SG_NSTATUS) {
                ++status_steps[status];
            }
            status = 0;
        }
        if (status != 0) {
            break;
        }
        for (i = 0; k > 0 && i < SG_NU; ++i) {
            double du = fabs(u[i] - u_prev[i]);
            if (du > du_max[i]) du_max[i] = du;
            du_sq[i] += du * du;
        }
        memcpy(u_prev, u, sizeof(u));
        for (i = 0; i < SG_NU; ++i) {
            if (fabs(u[i]) > u_abs[i]) u_abs[i] = fabs(u[i]);
        }
        if (sg_signals(&sw, t, x, ref, sig) != 0) {
            status_name = "signals_failed";
            break;
        }
        for (i = 0; i < SG_NMON; ++i) {
            mon_count[i] += check_monitor(i, sig, mon_max, mon_min_s, mon_max_s);
        }
        if (k % log_every == 0 || k == N - 1) {
            row[col++] = t;
            for (i = 0; i < SG_NX; ++i) row[col++] = x[i];
            for (i = 0; i < SG_NU; ++i) row[col++] = u[i];
            for (i = 0; i < SG_NREF; ++i) row[col++] = ref[i];
            for (i = 0; i < SG_NSIG_USED; ++i) row[col++] = sig[i];
            col += remote_path ? sg_remote_log(&g_remote, row + col) : sg_ctrl_log(&g_ctrl, row + col);
            write_row(csv, row, col);
        }
        rc = 0;
        for (i = 0; i < nsub; ++i) {
            rc |= rk4(&g_params, &pw, x, u, h / nsub);
#if SG_ANY_FINE && SG_NMON > 0
            {
                const double ts = t + (double)(i + 1) * (h / nsub);
                double rs[SG_NREF];
                if (sg_reference(&g_params, &sw, ts, rs) != 0 || sg_signals(&sw, ts, x, rs, sig) != 0) {
                    rc |= 4;
                    break;
                }
                for (j = 0; j < SG_NMON; ++j) {
                    if (sg_monitor_fine[j]) {
                        mon_fine[j] += check_monitor(j, sig, mon_max, mon_min_s, mon_max_s);
                    }
                }
            }
#endif
        }
        done = k + 1;
        if (rc != 0) {
            status_name = (rc & 4) ? "signals_failed" : "plant_nonfinite";
            break;
        }
    }
    if (status != 0) {
        status_name = (status > 0 && status < SG_NSTATUS) ? sg_status_names[status] : "unknown";
    }
    if (pil_csv && fclose(pil_csv) != 0) {
        free(times);
        return fail("cannot finish", pil_path);
    }
    if (fclose(csv) != 0 || rename(csv_tmp, csv_path) != 0) {
        free(times);
        return fail("cannot finish", csv_path);
    }

    js = fopen(js_tmp, "w");
    if (!js) {
        free(times);
        return fail("cannot write", js_tmp);
    }
    fprintf(js, "{\n  \"model\": \"%s\",\n  \"backend\": \"c\",\n  \"status\": \"%s\",\n  \"status_code\": %d,\n",
            SG_MODEL_NAME, status_name, status);
    fprintf(js, "  \"steps\": %ld,\n  \"steps_planned\": %ld,\n  \"advisory_steps\": %ld,\n",
            done, N, advisory_steps);
    fprintf(js, "  \"advisory_counts\": {");
    for (i = SG_STATUS_ADVISORY_MIN, j = 0; i < SG_NSTATUS; ++i, ++j) {
        fprintf(js, "%s\"%s\": %ld", j ? ", " : "", sg_status_names[i], status_steps[i]);
    }
    fprintf(js, "},\n  \"monitors\": {");
#if SG_NMON > 0
    for (i = 0; i < SG_NMON; ++i) {
        fprintf(js, "%s\n    \"%s\": {\"violations\": %ld, \"max_abs\": [", i ? "," : "", sg_monitor_names[i], mon_count[i]);
        for (j = 0; j < sg_monitor_size[i]; ++j) {
            fprintf(js, j ? ", %.17g" : "%.17g", mon_max[i][j]);
        }
        fprintf(js, "], \"min\": [");
        for (j = 0; j < sg_monitor_size[i]; ++j) {
            if (isfinite(mon_min_s[i][j])) fprintf(js, j ? ", %.17g" : "%.17g", mon_min_s[i][j]);
            else fprintf(js, j ? ", null" : "null");   /* nothing evaluated */
        }
        fprintf(js, "], \"max\": [");
        for (j = 0; j < sg_monitor_size[i]; ++j) {
            if (isfinite(mon_max_s[i][j])) fprintf(js, j ? ", %.17g" : "%.17g", mon_max_s[i][j]);
            else fprintf(js, j ? ", null" : "null");
        }
        fprintf(js, "]");
        if (sg_monitor_fine[i]) {
            fprintf(js, ", \"fine_violations\": %ld", mon_fine[i]);
        }
        fprintf(js, "}");
    }
#endif
    fprintf(js, "\n  },\n  \"command_increments\": {\"max\": [");
    for (i = 0; i < SG_NU; ++i) fprintf(js, i ? ", %.17g" : "%.17g", du_max[i]);
    fprintf(js, "], \"rms\": [");
    for (i = 0; i < SG_NU; ++i) fprintf(js, i ? ", %.17g" : "%.17g", done > 1 ? sqrt(du_sq[i] / (double)(done - 1)) : 0.0);
    fprintf(js, "], \"u_max_abs\": [");
    for (i = 0; i < SG_NU; ++i) fprintf(js, i ? ", %.17g" : "%.17g", u_abs[i]);
    fprintf(js, "]},\n");
    if (remote_path) {
        fprintf(js, "  \"pil\": {\"firmware_model\": \"%s\", \"params_bytes\": %lu, \"state_bytes\": %lu, "
                "\"real_bytes\": %u, \"instructions_per_tick_milli\": %lu, \"overhead_ticks\": %lu, \"cpuid\": %lu, "
                "\"stack_reserved_bytes\": %lu, \"stack_high_water_bytes\": %lu, \"init_param_check\": %d, "
                "\"steps_file\": \"pil_steps.csv\"},\n", g_remote.name, (unsigned long)g_remote.params_bytes,
                (unsigned long)g_remote.state_bytes, g_remote.real_size, (unsigned long)g_remote.ipt_milli,
                (unsigned long)g_remote.overhead_ticks, (unsigned long)g_remote.cpuid,
                (unsigned long)g_remote.stack_reserved, (unsigned long)g_remote.stack_high_water, param_check);
    }
    if (done > 0) {
        int64_t *sorted = (int64_t *)malloc((size_t)done * sizeof(int64_t));
        if (sorted) {
            memcpy(sorted, times, (size_t)done * sizeof(int64_t));
            qsort(sorted, (size_t)done, sizeof(int64_t), cmp_i64);
            fprintf(js, "  \"step_time_ns\": {\"median\": %lld, \"max\": %lld, \"p99\": %lld, \"min\": %lld}\n",
                    (long long)sorted[done / 2], (long long)sorted[done - 1],
                    (long long)sorted[(long)(0.99 * (double)(done - 1))], (long long)sorted[0]);
            free(sorted);
        }
    } else {
        fprintf(js, "  \"step_time_ns\": {}\n");
    }
    fprintf(js, "}\n");
    if (fclose(js) != 0 || rename(js_tmp, js_path) != 0) {
        free(times);
        return fail("cannot finish", js_path);
    }
    if (times_path) {
        FILE *tf = fopen(times_path, "wb");
        if (!tf || fwrite(times, sizeof(int64_t), (size_t)done, tf) != (size_t)done) {
            free(times);
            return fail("cannot write", times_path);
        }
        fclose(tf);
    }
    free(times);
    return 0;
}
