#include "fl_safety.h"
#include "fl_protocol.h"

static int positive_finite(float x)
{
    return x > 0.0f && fl_is_finite(x);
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
    return 0;
}

void fl_safety_command(fl_safety *s, uint64_t now_us, float torque_nm, int enable)
{
    int ok = fl_is_finite(torque_nm);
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

void fl_safety_disable(fl_safety *s)
{
    s->enable = 0;
}

fl_safety_output fl_safety_step(fl_safety *s, const fl_safety_inputs *in)
{
    fl_safety_output out;
    float limit = s->cfg.torque_limit_nm;
    float torque;
    uint16_t status = 0;
    int timed_out;

    /* 1. Timeout, by elapsed device time (not by tick): now - last > timeout. A clock read
     * before the command's stamp counts as no time elapsed. */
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
    }
    /* 2. Enable: no torque without ENABLE. */
    torque = s->enable ? s->requested_nm : 0.0f;
    /* 3. Faults: zero, disabled, and the drive stays off after the fault clears until a
     * command with ENABLE is accepted. */
    if (in->drive_fault || in->encoder_error) {
        status |= in->drive_fault ? FL_STATUS_DRIVE_FAULT : 0u;
        status |= in->encoder_error ? FL_STATUS_ENCODER_ERROR : 0u;
        s->enable = 0;
        torque = 0.0f;
    }
    out.drive_enable = s->enable;
    /* 4. Clamp to the device's limit L. */
    if (!(s->cfg.defects & FL_DEFECT_NO_CLAMP)) {
        if (torque > limit) {
            torque = limit;
            status |= FL_STATUS_TORQUE_SATURATED;
        } else if (torque < -limit) {
            torque = -limit;
            status |= FL_STATUS_TORQUE_SATURATED;
        }
    }
    /* 5. Position limit: beyond it, torque pushing further out is refused; pulling back is
     * applied. */
    if (out.drive_enable) {
        float q = in->position_rad;
        float qmax = s->cfg.position_limit_rad;
        if ((q > qmax && torque > 0.0f) || (q < -qmax && torque < 0.0f)) {
            torque = 0.0f;
            status |= FL_STATUS_POSITION_LIMIT;
        }
        status |= FL_STATUS_DRIVE_ENABLED;
    }
    out.torque_nm = torque;
    out.status = status;
    return out;
}
