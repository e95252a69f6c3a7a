/* The device's torque path: timeout by elapsed time, clamp, position limit, fault latch. */
#include "fl_test.h"
#include "fl_safety.h"
#include "tests.h"

static fl_safety make(uint32_t defects)
{
    fl_safety s;
    fl_safety_config cfg;
    cfg.torque_limit_nm = 5.0f;
    cfg.position_limit_rad = 0.5236f;
    cfg.timeout_us = 100000u;
    cfg.defects = defects;
    CHECK(fl_safety_init(&s, &cfg) == 0);
    return s;
}

static fl_safety_output at(fl_safety *s, uint64_t now, float q)
{
    fl_safety_inputs in;
    in.now_us = now;
    in.position_rad = q;
    in.encoder_error = 0;
    in.drive_fault = 0;
    return fl_safety_step(s, &in);
}

void test_safety_config_refused(void)
{
    fl_safety s;
    fl_safety_config cfg;
    float zero = 0.0f;
    cfg.torque_limit_nm = 5.0f;
    cfg.position_limit_rad = 0.5f;
    cfg.timeout_us = 100000u;
    cfg.defects = 0;
    CHECK(fl_safety_init(&s, &cfg) == 0);
    cfg.torque_limit_nm = -1.0f;
    CHECK(fl_safety_init(&s, &cfg) == -1);
    cfg.torque_limit_nm = zero / zero;    /* NaN */
    CHECK(fl_safety_init(&s, &cfg) == -1);
    cfg.torque_limit_nm = 1.0f / zero;    /* +inf */
    CHECK(fl_safety_init(&s, &cfg) == -1);
    cfg.torque_limit_nm = 5.0f;
    cfg.timeout_us = 0;
    CHECK(fl_safety_init(&s, &cfg) == -1);
}

void test_safety_start_disabled(void)
{
    /* Power-up: no command yet -> zero, drive disabled, COMMAND_TIMEOUT reported. */
    fl_safety s = make(0);
    fl_safety_output o = at(&s, 5, 0.0f);
    CHECK(o.torque_nm == 0.0f && !o.drive_enable);
    CHECK(o.status == FL_STATUS_COMMAND_TIMEOUT);
}

void test_safety_timeout_elapsed_time(void)
{
    /* The timeout is judged on elapsed device time: exactly 100 ms after the command it still
     * holds; 1 us later it is zero, disabled and stays so until a new enabling command. */
    fl_safety s = make(0);
    fl_safety_output o;
    fl_safety_command(&s, 1000000u, 1.5f, 1);
    o = at(&s, 1000000u + 100000u, 0.0f);
    CHECK(o.torque_nm == 1.5f && o.drive_enable && o.status == FL_STATUS_DRIVE_ENABLED);
    o = at(&s, 1000000u + 100001u, 0.0f);
    CHECK(o.torque_nm == 0.0f && !o.drive_enable);
    CHECK(o.status == FL_STATUS_COMMAND_TIMEOUT);
    /* A late-checked period (a stalled tick 300 ms on) is just as timed out. */
    o = at(&s, 1000000u + 400000u, 0.0f);
    CHECK(o.torque_nm == 0.0f && o.status == FL_STATUS_COMMAND_TIMEOUT);
    /* A command without ENABLE: the timeout bit goes, the drive stays off. */
    fl_safety_command(&s, 1500000u, 2.0f, 0);
    o = at(&s, 1500001u, 0.0f);
    CHECK(o.torque_nm == 0.0f && !o.drive_enable && o.status == 0);
    fl_safety_command(&s, 1600000u, 2.0f, 1);
    o = at(&s, 1600001u, 0.0f);
    CHECK(o.torque_nm == 2.0f && o.drive_enable);
}

void test_safety_timeout_defect(void)
{
    fl_safety s = make(FL_DEFECT_NO_TIMEOUT);
    fl_safety_output o;
    fl_safety_command(&s, 0u, 1.0f, 1);
    o = at(&s, 10000000u, 0.0f);
    CHECK(o.torque_nm == 1.0f && !(o.status & FL_STATUS_COMMAND_TIMEOUT));
}

void test_safety_clamp(void)
{
    /* |torque| above the 5 N m limit is clamped to it, with TORQUE_SATURATED; at the limit it
     * is applied as is. */
    fl_safety s = make(0);
    fl_safety_output o;
    fl_safety_command(&s, 0u, 8.0f, 1);
    o = at(&s, 1u, 0.0f);
    CHECK(o.torque_nm == 5.0f && (o.status & FL_STATUS_TORQUE_SATURATED));
    fl_safety_command(&s, 2u, -1e30f, 1);
    o = at(&s, 3u, 0.0f);
    CHECK(o.torque_nm == -5.0f && (o.status & FL_STATUS_TORQUE_SATURATED));
    fl_safety_command(&s, 4u, 5.0f, 1);
    o = at(&s, 5u, 0.0f);
    CHECK(o.torque_nm == 5.0f && !(o.status & FL_STATUS_TORQUE_SATURATED));
    s = make(FL_DEFECT_NO_CLAMP);
    fl_safety_command(&s, 0u, 8.0f, 1);
    o = at(&s, 1u, 0.0f);
    CHECK(o.torque_nm == 8.0f);
}

void test_safety_non_finite_command(void)
{
    fl_safety s = make(0);
    fl_safety_output o;
    float zero = 0.0f;
    fl_safety_command(&s, 0u, zero / zero, 1);
    o = at(&s, 1u, 0.0f);
    CHECK(o.torque_nm == 0.0f && !o.drive_enable);
}

void test_safety_position_limit(void)
{
    /* Beyond +-30 deg only torque pulling back is applied. */
    fl_safety s = make(0);
    fl_safety_output o;
    fl_safety_command(&s, 0u, 1.0f, 1);
    o = at(&s, 1u, 0.53f);
    CHECK(o.torque_nm == 0.0f && o.drive_enable && (o.status & FL_STATUS_POSITION_LIMIT));
    o = at(&s, 2u, -0.53f);
    CHECK(o.torque_nm == 1.0f && !(o.status & FL_STATUS_POSITION_LIMIT));
    o = at(&s, 3u, 0.52f);
    CHECK(o.torque_nm == 1.0f);
    fl_safety_command(&s, 4u, -1.0f, 1);
    o = at(&s, 5u, -0.53f);
    CHECK(o.torque_nm == 0.0f && (o.status & FL_STATUS_POSITION_LIMIT));
}

void test_safety_faults(void)
{
    /* A drive fault or an encoder error zeroes and disables at once; after it clears the drive
     * stays disabled, even under the old enabling command, until a new command with ENABLE is
     * accepted (the host latches the fault). */
    int kind;
    for (kind = 0; kind < 2; ++kind) {
        fl_safety s = make(0);
        fl_safety_output o;
        fl_safety_inputs in;
        uint16_t bit = kind ? FL_STATUS_ENCODER_ERROR : FL_STATUS_DRIVE_FAULT;
        fl_safety_command(&s, 0u, 8.0f, 1);
        in.now_us = 1u;
        in.position_rad = 0.0f;
        in.encoder_error = kind;
        in.drive_fault = !kind;
        o = fl_safety_step(&s, &in);
        /* no TORQUE_SATURATED: the 8 N m are not applied at all */
        CHECK(o.torque_nm == 0.0f && !o.drive_enable && o.status == bit);
        o = at(&s, 2u, 0.0f);
        CHECK(o.torque_nm == 0.0f && !o.drive_enable && o.status == 0);
        fl_safety_command(&s, 3u, 1.0f, 1);
        o = at(&s, 4u, 0.0f);
        CHECK(o.torque_nm == 1.0f && o.drive_enable && o.status == FL_STATUS_DRIVE_ENABLED);
    }
}
