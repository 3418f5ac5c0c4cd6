/* sg_binding.c -- the C side of safegen's Python binding of a generated controller
 * (safegen.controller): a handful of exported functions with plain pointer arguments, so that a
 * Python simulator (or any FFI) can drive the generated controller library without knowing its
 * struct layouts.  Generic over models like sg_harness.c: compiled per model against
 * generated/<model>/sg_harness_config.h and linked with the model's controller objects.
 *
 * The parameter struct is filled by the caller through the rows of sg_param_table (name, offset,
 * entries, kind); only rows inside the controller's struct are exported (the plant and scenario
 * belong to whatever simulator drives the controller).
 */
#include <stddef.h>

#include "sg_harness_config.h"

/* ctrl must be the first member of sg_params_t (the offsets below rely on it): a negative array size
 * fails the build otherwise */
typedef char sg_bind_ctrl_first[offsetof(sg_params_t, ctrl) == 0 ? 1 : -1];

/* sizes of the caller-owned buffers */
size_t sg_bind_params_size(void) { return sizeof(sg_ctrl_params_t); }
size_t sg_bind_state_size(void) { return sizeof(sg_ctrl_state_t); }
int sg_bind_nmeas(void) { return SG_NMEAS; }
int sg_bind_nref(void) { return SG_NREF; }
int sg_bind_nu(void) { return SG_NU; }

/* Row i of the controller's parameter table: returns 0 and fills name/offset/size/kind (SG_PARAM_DOUBLE,
 * SG_PARAM_INT, SG_PARAM_FLOAT), or -1 past the last row.  Offsets are relative to the controller's
 * parameter struct. */
int sg_bind_param_row(int i, const char **name, size_t *offset, int *size, int *kind)
{
    int k, row = 0;
    for (k = 0; k < SG_NPARAM_ENTRIES; ++k) {
        const sg_param_entry_t *e = &sg_param_table[k];
        if (e->offset >= sizeof(sg_ctrl_params_t)) { /* ctrl is the first member of sg_params_t */
            continue;
        }
        if (row++ == i) {
            *name = e->name;
            *offset = e->offset;
            *size = e->size;
            *kind = e->kind;
            return 0;
        }
    }
    return -1;
}

int sg_bind_init(const void *params, void *state)
{
    return SG_CTRL_INIT((const sg_ctrl_params_t *)params, (sg_ctrl_state_t *)state);
}

int sg_bind_step(const void *params, void *state, const double *meas, const double *ref, double *cmd)
{
    return SG_CTRL_STEP((const sg_ctrl_params_t *)params, (sg_ctrl_state_t *)state, meas, ref, cmd);
}

int sg_bind_param_check(const void *params)
{
    return SG_CTRL_PARAM_CHECK((const sg_ctrl_params_t *)params);
}

const char *sg_bind_param_name(int index)
{
    return SG_CTRL_PARAM_NAME(index);
}

/* The controller's logged quantities (LogSignal order, as in trajectory.csv); returns the count. */
int sg_bind_log(const void *state, double *out)
{
    return sg_ctrl_log((const sg_ctrl_state_t *)state, out);
}

/* An empty call: its cost is the binding's per-call overhead (safegen.benchmarks.binding). */
int sg_bind_nop(const void *params, void *state, const double *meas, const double *ref, double *cmd)
{
    (void)params; (void)state; (void)meas; (void)ref; (void)cmd;
    return 0;
}
