/* The device's own torque path: command timeout, enable, faults, torque clamp, position limit
 * (docs/hardware.md, "What the device must enforce on its own"; in that order each period).
 *
 * Pure logic (no hardware, no protocol): fl_device feeds it every accepted command and asks it,
 * once per period, for the torque to write and the status bits to report. Unit-tested on its
 * own (test/test_safety.c).
 */
#ifndef FL_SAFETY_H
#define FL_SAFETY_H

#include <stdint.h>

/* Status bits of a sample (docs/hardware.md, "Status bits"). */
#define FL_STATUS_DRIVE_ENABLED    (1u << 0)
#define FL_STATUS_DRIVE_FAULT      (1u << 1)
#define FL_STATUS_ENCODER_ERROR    (1u << 2)
#define FL_STATUS_ADC_OVERRANGE    (1u << 3)
#define FL_STATUS_COMMAND_TIMEOUT  (1u << 4)
#define FL_STATUS_TORQUE_SATURATED (1u << 5)
#define FL_STATUS_POSITION_LIMIT   (1u << 6)

/* Deliberate defects, only to show that flexlink-device-check catches each (never on a rig). */
#define FL_DEFECT_NO_CLAMP         (1u << 0)  /* the torque is not clamped */
#define FL_DEFECT_NO_TIMEOUT       (1u << 1)  /* the command timeout never fires */
/* (the protocol's defects, FL_DEFECT_* bits 8 and up, are in fl_device.h) */

typedef struct fl_safety_config {
    float torque_limit_nm;      /* |torque| applied never exceeds it (> 0) */
    float position_limit_rad;   /* beyond +-it, torque pushing further out is not applied (> 0) */
    uint32_t timeout_us;        /* no accepted command for longer -> zero, drive disabled (> 0) */
    uint32_t defects;           /* FL_DEFECT_* (0 on a rig) */
} fl_safety_config;

/* What the period's hardware reads said. */
typedef struct fl_safety_inputs {
    uint64_t now_us;       /* device clock now */
    float position_rad;    /* hub angle (only meaningful without encoder_error) */
    int encoder_error;     /* the encoder read failed: the angle is unknown */
    int drive_fault;       /* the drive reports a fault now */
} fl_safety_inputs;

/* What to write for the period. */
typedef struct fl_safety_output {
    float torque_nm;       /* torque to write (0 whenever drive_enable is 0) */
    int drive_enable;      /* the drive's enable line */
    uint16_t status;       /* FL_STATUS_* bits of this period's sample */
} fl_safety_output;

typedef struct fl_safety {
    fl_safety_config cfg;
    int have_command;          /* a command was accepted since start (or since the last stop) */
    uint64_t last_command_us;  /* when the latest command was accepted */
    float requested_nm;        /* its torque */
    int enable;                /* its ENABLE flag; cleared by a timeout or a fault, so the
                                  drive stays off until a command with ENABLE is accepted */
} fl_safety;

/* 0 on success, -1 if a limit is not a finite positive value. */
int fl_safety_init(fl_safety *s, const fl_safety_config *cfg);
/* An accepted command (torque must be finite; a non-finite one is taken as 0, drive disabled). */
void fl_safety_command(fl_safety *s, uint64_t now_us, float torque_nm, int enable);
/* Drop the command in force: zero torque, drive disabled, until the next accepted command
 * (a new session, a host that said stop). */
void fl_safety_stop(fl_safety *s);
/* A fault seen between decisions: the drive stays off until a command with ENABLE. */
void fl_safety_disable(fl_safety *s);
/* The period's decision. */
fl_safety_output fl_safety_step(fl_safety *s, const fl_safety_inputs *in);

#endif
