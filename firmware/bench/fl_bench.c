/* fl_bench [REPEATS]: what the reference device costs per period on this CPU.
 *
 * Times, each as the median of REPEATS rounds (each operation's batch of N calls in every round) (the batch amortises the
 * clock's own cost), in nanoseconds per call:
 *   compress  one SHA-256 compression (fl_sha256 of 55 bytes: one block), the baseline;
 *   period    one sample period in a session: fl_device_tick (decision, drive write, sensor
 *             reads, the sample's MAC, send) and fl_device_receive of one command (its MAC);
 *   tick      fl_device_tick alone;
 *   command   fl_device_receive of one valid command alone;
 *   hello     fl_device_receive of a hello (MAC, session key, challenge).
 * Prints one "name median_ns p90_ns ratio_to_compress" line each; the fake board's callbacks do
 * nothing, so this is the library's own cost (on a board, add the I/O).
 */
#define _POSIX_C_SOURCE 200809L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "fl_device.h"

#define N 100          /* short batches: a preemption spoils few of them */

static uint64_t clock_us;
static uint64_t b_now(void *c) { (void)c; return clock_us; }
static int b_enc(void *c, uint32_t *n) { (void)c; *n = 123; return 0; }
static int b_strain(void *c, float *v) { (void)c; *v = 0.1f; return 0; }
static void b_drive(void *c, float t, int e) { (void)c; (void)t; (void)e; }
static int b_fault(void *c) { (void)c; return 0; }
static int b_random(void *c, uint8_t *o, size_t n) { (void)c; memset(o, 0x5a, n); return 0; }
static volatile uint8_t sink;
static void b_send(void *c, const uint8_t *d, size_t n, uint16_t p) { (void)c; (void)p; sink = d[n - 1]; }

static fl_device dev;
static fl_hmac_key k, sk;
static uint32_t session, seq;

static double now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec * 1e9 + (double)t.tv_nsec;
}

static void command(void)
{
    uint8_t pkt[FL_COMMAND_SIZE];
    fl_command c;
    c.session = session; c.seq = ++seq; c.host_time_us = 0; c.torque = 1.0f; c.flags = 1;
    fl_encode_command(&sk, &c, pkt);
    clock_us += 1;
    fl_device_receive(&dev, pkt, sizeof pkt, 0x7f000001u, 5000);
}

static void setup(void)
{
    static const uint8_t key[32] = {1};
    fl_hal hal = {NULL, b_now, b_enc, b_strain, b_drive, b_fault, b_random, b_send};
    fl_device_config cfg;
    uint8_t hello[FL_HELLO_SIZE], nonce[16];
    memset(&cfg, 0, sizeof cfg);
    memcpy(cfg.key, key, 32);
    cfg.host_ipv4 = 0x7f000001u;
    cfg.torque_limit_nm = 10.0f;
    cfg.position_limit_rad = 0.5236f;
    cfg.timeout_us = 100000u;
    cfg.counts_per_rev = 16000u;
    cfg.counter_bits = 32u;
    if (fl_device_boot(&dev, &cfg, &hal) != 0) exit(1);
    fl_hmac_key_init(&k, key, 32);
    memset(nonce, 3, 16);
    fl_encode_hello(&k, nonce, hello);
    fl_device_receive(&dev, hello, sizeof hello, 0x7f000001u, 5000);
    session = dev.pending_session;
    fl_session_key(&k, dev.boot_nonce, session, nonce, &sk, NULL);
    seq = 0;
    command();
}

static int cmp(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

typedef void (*op_fn)(int i);
static uint8_t msg[64], hello_pkt[FL_HELLO_SIZE];
static void op_compress(int i) { uint8_t d[32]; msg[0] = (uint8_t)i; fl_sha256(msg, 55, d); sink = d[0]; }
static void op_tick(int i) { (void)i; clock_us += 1000; fl_device_tick(&dev, 1); }
static void op_period(int i) { op_tick(i); command(); }
static void op_command(int i) { (void)i; command(); }
static void op_hello(int i)
{
    (void)i;
    fl_device_receive(&dev, hello_pkt, sizeof hello_pkt, 0x7f000001u, 5000);
}

/* One batch of N calls of op: ns per call. */
static double batch(op_fn op)
{
    double t0 = now_ns();
    int i;
    for (i = 0; i < N; ++i) op(i);
    return (now_ns() - t0) / N;
}

int main(int argc, char **argv)
{
    int repeats = argc > 1 ? atoi(argv[1]) : 51;
    static const struct { const char *name; op_fn op; } ops[] = {
        {"compress", op_compress}, {"period", op_period}, {"tick", op_tick},
        {"command", op_command}, {"hello", op_hello}};
    double t[5][1001], base = 0;
    size_t j;
    int r;
    uint8_t nonce[16];
    if (repeats < 1) repeats = 1;
    if (repeats > 1001) repeats = 1001;
    setup();
    memset(nonce, 4, 16);
    fl_encode_hello(&k, nonce, hello_pkt);
    /* The operations take turns in every round, so a change of the machine's load during the
     * run reaches all of them alike, the baseline too. */
    for (r = 0; r < repeats; ++r) {
        for (j = 0; j < 5; ++j) t[j][r] = batch(ops[j].op);
    }
    printf("fl_bench: %d rounds of %d calls each, ns per call (median, p90, median / compress)\n",
           repeats, N);
    for (j = 0; j < 5; ++j) {
        double med, p90;
        qsort(t[j], (size_t)repeats, sizeof t[j][0], cmp);
        med = t[j][repeats / 2];
        p90 = t[j][(repeats * 9) / 10];
        if (j == 0) base = med;
        printf("%s %.1f %.1f %.2f\n", ops[j].name, med, p90, med / base);
    }
    return 0;
}
