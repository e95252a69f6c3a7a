/* The flexlink reference device: protocol v3's device side over a lab's hardware.
 *
 * docs/firmware.md says how to build it into a board; docs/hardware.md, "The device protocol
 * (version 3)", is the contract this implements (state machine, packets, limits). No heap, no
 * OS call: the application owns one fl_device (a static variable), gives it its hardware as
 * callbacks (fl_hal), hands it every received UDP datagram (fl_device_receive) and calls
 * fl_device_tick once per sample period from its timer. Both calls must come from the same
 * context (or the application serialises them): the library takes no locks.
 */
#ifndef FL_DEVICE_H
#define FL_DEVICE_H

#include <stddef.h>
#include <stdint.h>
#include "fl_protocol.h"
#include "fl_safety.h"
#include "fl_sha256.h"

/* Deliberate protocol defects, only to show that flexlink-device-check catches each one (never
 * on a rig); the torque path's are FL_DEFECT_NO_CLAMP and FL_DEFECT_NO_TIMEOUT (fl_safety.h). */
#define FL_DEFECT_ANY_ADDRESS     (1u << 8)   /* commands and hellos from any address */
#define FL_DEFECT_ACCEPT_REPLAY   (1u << 9)   /* the command seq rule is not checked */
#define FL_DEFECT_ACCEPT_BAD_MAC  (1u << 10)  /* command MACs are not checked */
#define FL_DEFECT_STREAM_TO_SENDER (1u << 11) /* samples go to the sender of any datagram */
#define FL_DEFECT_NO_RESTART_DETECTION (1u << 12) /* the same boot nonce every boot (zeros) */
#define FL_DEFECT_REPLAY_AFTER_RESTART (1u << 13) /* the session survives a reboot (see
                                                     fl_device_restore_session) */

/* The hardware, as callbacks. Every pointer must be set; ctx is passed back to each. */
typedef struct fl_hal {
    void *ctx;
    /* Device clock [us] since boot, monotonic. */
    uint64_t (*now_us)(void *ctx);
    /* The raw quadrature counter (0 at boot, wraps at the counter width): 0, or nonzero on an
     * encoder error (the count is then ignored). */
    int (*read_encoder)(void *ctx, uint32_t *count);
    /* The strain amplifier output [V]: 0, or 1 if the ADC is over range (the value is still
     * sent), or negative on a read error (sent as 0 V with ADC_OVERRANGE). */
    int (*read_strain)(void *ctx, float *volts);
    /* The period's torque [N m] and the drive's enable line (torque is 0 when enable is 0). */
    void (*write_drive)(void *ctx, float torque_nm, int enable);
    /* Nonzero while the drive reports a fault. */
    int (*drive_fault)(void *ctx);
    /* n bytes from a true random source (a hardware TRNG); 0 on success. */
    int (*random_bytes)(void *ctx, uint8_t *out, size_t n);
    /* Send one datagram to the configured host address at UDP port `port`. */
    void (*send)(void *ctx, const uint8_t *data, size_t len, uint16_t port);
} fl_hal;

typedef struct fl_device_config {
    uint8_t key[FL_KEY_SIZE];    /* the pre-shared key K (copied into HMAC states; wipe yours) */
    uint32_t host_ipv4;          /* the configured host's IPv4 address, as the u32 a.b.c.d ->
                                    (a << 24) | (b << 16) | (c << 8) | d */
    float torque_limit_nm;       /* L: the contract's 10 N m, or the drive's rating */
    float position_limit_rad;    /* the contract's 30 deg = 0.5235988 rad */
    uint32_t timeout_us;         /* the contract's 100000 */
    float home_angle_rad;        /* hub angle at boot (the link is assumed there) */
    uint32_t counts_per_rev;     /* encoder counts per revolution after x4 decoding (16000) */
    uint32_t counter_bits;       /* counter width, 8..32 (32) */
    uint32_t defects;            /* FL_DEFECT_* (0 on a rig) */
} fl_device_config;

/* Counters of what the device did, for a host port's log (not on the wire). */
typedef struct fl_device_counters {
    uint32_t dropped[FL_VERDICT_COUNT];  /* by fl_verdict */
    uint32_t hellos;                     /* challenges sent */
    uint32_t sessions;                   /* sessions activated */
    uint32_t commands;                   /* commands accepted */
    uint32_t samples;                    /* samples sent */
} fl_device_counters;

typedef struct fl_device {
    fl_device_config cfg;        /* key wiped after init */
    fl_hal hal;
    fl_hmac_key k;               /* K's HMAC states */
    uint8_t boot_nonce[FL_NONCE_SIZE];
    uint32_t handshakes;         /* the last session number given out this boot */
    int has_pending;
    uint32_t pending_session;
    fl_hmac_key pending_sk;
    int has_active;
    uint32_t active_session;
    fl_hmac_key active_sk;
    uint32_t last_command_seq;
    uint32_t next_sample_seq;
    uint16_t sample_port;
    uint64_t last_sample_us;     /* keeps device_time_us strictly increasing */
    int sent_sample;             /* a sample was sent in this session */
    int encoder_error;           /* the last encoder read failed */
    float position_rad;          /* the angle at the last good read */
    fl_safety safety;
    fl_device_counters counters;
} fl_device;

/* Boot: check the configuration, draw the boot nonce, drive disabled. 0 on success; -1 on a bad
 * configuration, -2 if the random source failed (the device must not run then: a nonce it
 * cannot draw fresh would let a recording of an earlier boot through). */
int fl_device_boot(fl_device *dev, const fl_device_config *cfg, const fl_hal *hal);
/* One received datagram from src_ipv4:src_port. Returns FL_OK if it was taken (a hello answered
 * or a command accepted), else why it was dropped. */
fl_verdict fl_device_receive(fl_device *dev, const uint8_t *data, size_t len, uint32_t src_ipv4,
                             uint16_t src_port);
/* One sample instant. periods: sample periods since the previous call (1 normally; more if the
 * application missed ticks: the sample seq then skips, as the contract says). Writes the
 * drive, reads the sensors and, in a session, sends the sample. */
void fl_device_tick(fl_device *dev, uint32_t periods);
/* What the FL_DEFECT_REPLAY_AFTER_RESTART defect keeps in "non-volatile memory". */
typedef struct fl_saved_session {
    uint32_t number;
    uint16_t port;
    fl_hmac_key sk;
} fl_saved_session;
/* 1 and the active session in *out, or 0 if there is none. */
int fl_device_save_session(const fl_device *dev, fl_saved_session *out);
/* Only with FL_DEFECT_REPLAY_AFTER_RESTART (else -1, nothing changed): after boot, take a
 * session saved by an earlier boot as active, with its sequence state lost (last command seq
 * 0), so that boot's recorded commands are accepted again. The defect a correct device never
 * has: its session keys live in RAM only. */
int fl_device_restore_session(fl_device *dev, const fl_saved_session *saved);
/* Zero torque, drive disabled (the application's shutdown path). */
void fl_device_halt(fl_device *dev);

#endif
