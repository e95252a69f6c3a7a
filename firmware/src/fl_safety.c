#include "fl_safety.h"

/* Finite and > 0 without <math.h> (isfinite is C99 but pulls libm on some toolchains):
 * NaN fails every comparison, infinity fails the upper bound. */
static int positive_finite(float x)
{
    return x > 0.0f && x <= 3.4028234e38f;
}

static int finite(float x)
{
    return x >= -3.4028234e38f && x <= 3.4028234e38f;
}

int fl_safety_init(fl_safety *s, const fl_safety_config *cfg)
{
    if (!positive_finite(cfg->torque_limit_nm) || !positive_finite(cfg->position_limit_rad)
        || cfg->timeout_us == 0u) {
        return -1;
    }
    s->cfg = *cfg;
    s->have_command = 0;
    s->last_command_us = 0;
    s->requested_nm = 0.0f;
    s->enable = 0;
    s->fault_latched = 0;
    return 0;
}

void fl_safety_command(fl_safety *s, uint64_t now_us, float torque_nm, int enable)
{
    int ok = finite(torque_nm);
    s->have_command = 1;
    s->last_command_us = now_us;
    s->requested_nm = ok ? torque_nm : 0.0f;
    s->enable = ok && enable;
}

void fl_safety_stop(fl_safety *s)
{
    s->have_command = 0;
    s->requested_nm = 0.0f;
    s->enable = 0;
}

int fl_safety_clear_fault(fl_safety *s, int drive_fault_now)
{
    if (drive_fault_now) {
        return -1;
    }
    s->fault_latched = 0;
    return 0;
}

fl_safety_output fl_safety_step(fl_safety *s, const fl_safety_inputs *in)
{
    fl_safety_output out;
    float torque = s->requested_nm;
    float limit = s->cfg.torque_limit_nm;
    uint16_t status = 0;
    int timed_out;

    /* Elapsed time, not ticks: now - last > timeout (u64 microseconds never wrap in practice,
     * and a clock read before the command's stamp counts as no time elapsed). */
    timed_out = !s->have_command
        || (in->now_us > s->last_command_us
            && in->now_us - s->last_command_us > (uint64_t)s->cfg.timeout_us);
    if (s->cfg.defects & FL_DEFECT_NO_TIMEOUT) {
        timed_out = 0;
    }
    if (timed_out) {
        /* Zero and disabled until a newly accepted command enables the drive again. */
        status |= FL_STATUS_COMMAND_TIMEOUT;
        s->requested_nm = 0.0f;
        s->enable = 0;
        torque = 0.0f;
    }
    if (in->drive_fault) {
        s->fault_latched = 1;
        s->enable = 0;     /* after the latch is cleared, a new command must enable again */
    }
    if (s->fault_latched) {
        status |= FL_STATUS_DRIVE_FAULT;
    }
    if (in->encoder_error) {
        status |= FL_STATUS_ENCODER_ERROR;
    }
    out.drive_enable = s->enable && !s->fault_latched && !in->encoder_error;
    if (!out.drive_enable) {
        torque = 0.0f;
    }
    if (!(s->cfg.defects & FL_DEFECT_NO_CLAMP)) {
        if (torque > limit) {
            torque = limit;
            status |= FL_STATUS_TORQUE_SATURATED;
        } else if (torque < -limit) {
            torque = -limit;
            status |= FL_STATUS_TORQUE_SATURATED;
        }
    }
    if (out.drive_enable) {
        float q = in->position_rad;
        float qmax = s->cfg.position_limit_rad;
        if ((q > qmax && torque > 0.0f) || (q < -qmax && torque < 0.0f)) {
            torque = 0.0f;     /* pushing further out: refused; pulling back is applied */
            status |= FL_STATUS_POSITION_LIMIT;
        }
        status |= FL_STATUS_DRIVE_ENABLED;
    }
    out.torque_nm = torque;
    out.status = status;
    return out;
}
