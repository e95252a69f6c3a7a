/* flexlink_device: the reference device library on a POSIX host, over UDP, against the
 * simulated rig (docs/firmware.md, "The host build").
 *
 * The library (src/) is the device; this file is its board: the clock is CLOCK_MONOTONIC, the
 * random source /dev/urandom, the network a UDP socket, and the drive and sensors are a child
 * process, `PYTHON -m flexlink_sim.rig_pipe`, that integrates the simulated rig one period per
 * exchange over two pipes. It takes udp_emulator's main flags and writes the same ready file.
 * Exit status: 0 after SIGINT/SIGTERM or --stop-after, 1 if the rig process failed, 2 on bad
 * arguments, an unusable key file or a port that cannot be bound.
 */
#define _POSIX_C_SOURCE 200809L

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <sched.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/select.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "fl_device.h"

#define MAX_CATCH_UP_US 1000000u   /* a longer stall restarts the schedule (as udp_emulator) */

typedef struct options {
    const char *bind, *allow_host, *key_file, *ready_file, *log, *python, *params, *nvram;
    long port;
    double period, initial_position, device_timeout, position_limit, torque_limit, stop_after;
    long seed, counter_bits, encoder_start;
    int no_sensor_noise;
    uint32_t defects;
} options;

typedef struct board {
    int sock;
    uint32_t host_ip;                /* network order, for sendto */
    struct timespec boot;
    int to_rig, from_rig;            /* pipes to the rig process */
    pid_t rig_pid;
    int rig_failed;
    uint32_t periods;                /* periods the next read integrates */
    float torque;
    int enable;
    uint32_t count;
    float strain_volts;
    int urandom;
} board;

static volatile sig_atomic_t stop_requested = 0;

static void on_signal(int sig)
{
    (void)sig;
    stop_requested = 1;
}

static const struct { const char *name; uint32_t bit; } DEFECTS[] = {
    {"no-clamp", FL_DEFECT_NO_CLAMP},
    {"no-timeout", FL_DEFECT_NO_TIMEOUT},
    {"any-address", FL_DEFECT_ANY_ADDRESS},
    {"accept-replay", FL_DEFECT_ACCEPT_REPLAY},
    {"accept-bad-mac", FL_DEFECT_ACCEPT_BAD_MAC},
    {"stream-to-sender", FL_DEFECT_STREAM_TO_SENDER},
    {"no-restart-detection", FL_DEFECT_NO_RESTART_DETECTION},
    {"replay-after-restart", FL_DEFECT_REPLAY_AFTER_RESTART},
};

/* ---------------------------------------------------------------- the board's callbacks */
static uint64_t b_now_us(void *ctx)
{
    board *b = (board *)ctx;
    struct timespec t;
    int64_t ns;
    clock_gettime(CLOCK_MONOTONIC, &t);
    ns = (int64_t)(t.tv_sec - b->boot.tv_sec) * 1000000000 + (int64_t)(t.tv_nsec - b->boot.tv_nsec);
    return (uint64_t)(ns / 1000);
}

static int write_all(int fd, const uint8_t *p, size_t n)
{
    while (n > 0) {
        ssize_t w = write(fd, p, n);
        if (w < 0 && errno == EINTR) continue;
        if (w <= 0) return -1;
        p += w;
        n -= (size_t)w;
    }
    return 0;
}

static int read_all(int fd, uint8_t *p, size_t n)
{
    while (n > 0) {
        ssize_t r = read(fd, p, n);
        if (r < 0 && errno == EINTR) continue;
        if (r <= 0) return -1;
        p += r;
        n -= (size_t)r;
    }
    return 0;
}

/* The sensors at this instant: the rig integrates the periods since the last read with the
 * torque just written (flexlink_sim/rig_pipe.py, "step" and "sample"). */
static int b_read_encoder(void *ctx, uint32_t *count)
{
    board *b = (board *)ctx;
    uint8_t step[12], sample[8];
    if (b->rig_failed) return -1;
    fl_put_u32(step, b->periods);
    fl_put_f32(step + 4, b->enable ? b->torque : 0.0f);
    fl_put_u32(step + 8, b->enable ? 1u : 0u);
    if (write_all(b->to_rig, step, sizeof step) != 0 || read_all(b->from_rig, sample, sizeof sample) != 0) {
        b->rig_failed = 1;
        return -1;
    }
    b->count = fl_get_u32(sample);
    b->strain_volts = fl_get_f32(sample + 4);
    *count = b->count;
    return 0;
}

static int b_read_strain(void *ctx, float *volts)
{
    board *b = (board *)ctx;
    *volts = b->strain_volts;
    return b->rig_failed ? -1 : 0;
}

static void b_write_drive(void *ctx, float torque, int enable)
{
    board *b = (board *)ctx;
    b->torque = torque;
    b->enable = enable;
}

static int b_drive_fault(void *ctx)
{
    (void)ctx;
    return 0;
}

static int b_random(void *ctx, uint8_t *out, size_t n)
{
    board *b = (board *)ctx;
    return read_all(b->urandom, out, n);
}

static void b_send(void *ctx, const uint8_t *data, size_t len, uint16_t port)
{
    board *b = (board *)ctx;
    struct sockaddr_in to;
    memset(&to, 0, sizeof to);
    to.sin_family = AF_INET;
    to.sin_addr.s_addr = b->host_ip;
    to.sin_port = htons(port);
    /* A host that went away: keep sampling, as a device would. */
    (void)sendto(b->sock, data, len, 0, (struct sockaddr *)&to, sizeof to);
}

/* ---------------------------------------------------------------- set-up */
static int usage(const char *why)
{
    fprintf(stderr, "flexlink_device: %s\n"
        "usage: flexlink_device --key-file K [--port P] [--bind ADDR] [--allow-host ADDR]\n"
        "       [--ready-file F] [--period S] [--initial-position RAD] [--torque-limit NM]\n"
        "       [--device-timeout S] [--position-limit RAD] [--params YAML] [--seed N]\n"
        "       [--no-sensor-noise] [--counter-bits N] [--encoder-start N] [--python PATH]\n"
        "       [--log FILE] [--stop-after S] [--defect NAME]... [--nvram PATH]\n"
        "defects (never on a rig): no-clamp no-timeout any-address accept-replay\n"
        "       accept-bad-mac stream-to-sender no-restart-detection replay-after-restart\n"
        "       (replay-after-restart keeps its session in --nvram PATH, default KEY_FILE.nvram)\n",
        why);
    return 2;
}

static int parse_double(const char *text, double *out)
{
    char *end;
    errno = 0;
    *out = strtod(text, &end);
    return errno == 0 && end != text && *end == '\0' && *out == *out
        && *out < 1e300 && *out > -1e300 ? 0 : -1;
}

static int parse_long(const char *text, long *out)
{
    char *end;
    errno = 0;
    *out = strtol(text, &end, 10);
    return errno == 0 && end != text && *end == '\0' ? 0 : -1;
}

/* The interpreter for the rig process: $FLEXLINK_PYTHON, else the source tree's venv beside
 * this binary (build/firmware/flexlink_device -> .venv/bin/python), else python3 on PATH. */
static const char *default_python(void)
{
    static char path[4096];
    ssize_t n;
    char *cut;
    int up;
    if (getenv("FLEXLINK_PYTHON") != NULL && *getenv("FLEXLINK_PYTHON") != '\0') {
        return getenv("FLEXLINK_PYTHON");
    }
    n = readlink("/proc/self/exe", path, sizeof path - 32);
    if (n > 0) {
        path[n] = '\0';
        for (up = 0, cut = path; up < 3 && cut != NULL; ++up) {
            cut = strrchr(path, '/');
            if (cut != NULL) *cut = '\0';
        }
        if (cut != NULL) {
            strcat(path, "/.venv/bin/python");
            if (access(path, X_OK) == 0) return path;
        }
    }
    return "python3";
}

static int parse_args(int argc, char **argv, options *o, char *why, size_t why_len)
{
    int i;
    memset(o, 0, sizeof *o);
    o->bind = "127.0.0.1";
    o->allow_host = "127.0.0.1";
    o->port = 47000;
    o->period = 1e-3;
    o->device_timeout = 0.1;
    o->position_limit = 0.52359877559829882;   /* 30 deg */
    o->torque_limit = -1.0;                    /* the rig's (the model's torque_limit) */
    o->stop_after = -1.0;
    o->counter_bits = 32;
    o->python = default_python();
    for (i = 1; i < argc; ++i) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        int bad = 0, takes = 1;
        if (strcmp(a, "--no-sensor-noise") == 0) {
            o->no_sensor_noise = 1;
            takes = 0;
        } else if (v == NULL) {
            snprintf(why, why_len, "%s needs a value (or is unknown)", a);
            return -1;
        } else if (strcmp(a, "--bind") == 0) o->bind = v;
        else if (strcmp(a, "--allow-host") == 0 || strcmp(a, "--host") == 0) o->allow_host = v;
        else if (strcmp(a, "--key-file") == 0) o->key_file = v;
        else if (strcmp(a, "--ready-file") == 0) o->ready_file = v;
        else if (strcmp(a, "--log") == 0) o->log = v;
        else if (strcmp(a, "--python") == 0) o->python = v;
        else if (strcmp(a, "--params") == 0) o->params = v;
        else if (strcmp(a, "--nvram") == 0) o->nvram = v;
        else if (strcmp(a, "--port") == 0) bad = parse_long(v, &o->port) || o->port < 0 || o->port > 65535;
        else if (strcmp(a, "--period") == 0) bad = parse_double(v, &o->period) || o->period < 1e-4 || o->period > 0.1;
        else if (strcmp(a, "--initial-position") == 0) bad = parse_double(v, &o->initial_position);
        else if (strcmp(a, "--device-timeout") == 0) bad = parse_double(v, &o->device_timeout) || o->device_timeout < 0 || o->device_timeout > 10;
        else if (strcmp(a, "--position-limit") == 0) bad = parse_double(v, &o->position_limit) || o->position_limit <= 0;
        else if (strcmp(a, "--torque-limit") == 0) bad = parse_double(v, &o->torque_limit) || o->torque_limit <= 0;
        else if (strcmp(a, "--stop-after") == 0) bad = parse_double(v, &o->stop_after) || o->stop_after < 0;
        else if (strcmp(a, "--seed") == 0) bad = parse_long(v, &o->seed);
        else if (strcmp(a, "--counter-bits") == 0) bad = parse_long(v, &o->counter_bits) || o->counter_bits < 8 || o->counter_bits > 32;
        else if (strcmp(a, "--encoder-start") == 0) bad = parse_long(v, &o->encoder_start) || o->encoder_start < 0;
        else if (strcmp(a, "--defect") == 0) {
            size_t k;
            bad = 1;
            for (k = 0; k < sizeof DEFECTS / sizeof DEFECTS[0]; ++k) {
                if (strcmp(v, DEFECTS[k].name) == 0) {
                    o->defects |= DEFECTS[k].bit;
                    bad = 0;
                }
            }
        } else {
            snprintf(why, why_len, "unknown option %s", a);
            return -1;
        }
        if (bad) {
            snprintf(why, why_len, "bad value for %s: %s (period 1e-4..0.1 s, device timeout "
                     "0..10 s, limits > 0, port 0..65535, counter bits 8..32)", a, v);
            return -1;
        }
        i += takes;
    }
    if (o->key_file == NULL) {
        snprintf(why, why_len, "--key-file is required (64 hex characters on one line, mode 0600)");
        return -1;
    }
    return 0;
}

/* The key file's rules (docs/hardware.md, "Keys"): a regular file, no access for group or
 * others, exactly one line of 64 hex characters (a trailing newline allowed). */
static int load_key(const char *path, uint8_t key[32])
{
    struct stat st;
    char text[160];
    size_t n, i;
    int fd;
    ssize_t r;
    if (stat(path, &st) != 0) {
        fprintf(stderr, "flexlink_device: key file %s: cannot read it (%s)\n", path, strerror(errno));
        return -1;
    }
    if (!S_ISREG(st.st_mode)) {
        fprintf(stderr, "flexlink_device: key file %s is not a regular file\n", path);
        return -1;
    }
    if (st.st_mode & 077) {
        fprintf(stderr, "flexlink_device: key file %s is accessible by group or others (mode %04o); "
                "the key must be private: run `chmod 600 %s`\n", path, (unsigned)(st.st_mode & 07777), path);
        return -1;
    }
    fd = open(path, O_RDONLY);
    r = fd < 0 ? -1 : read(fd, text, sizeof text - 1);
    if (fd >= 0) close(fd);
    if (r < 0) {
        fprintf(stderr, "flexlink_device: key file %s: cannot read it (%s)\n", path, strerror(errno));
        return -1;
    }
    n = (size_t)r;
    text[n] = '\0';
    if (n > 0 && text[n - 1] == '\n') text[--n] = '\0';
    if (n > 0 && text[n - 1] == '\r') text[--n] = '\0';
    if (n != 64) {
        fprintf(stderr, "flexlink_device: key file %s must hold exactly one line of 64 hexadecimal "
                "characters (the 32-byte key)\n", path);
        return -1;
    }
    for (i = 0; i < 32; ++i) {
        unsigned v;
        char pair[3];
        pair[0] = text[2 * i];
        pair[1] = text[2 * i + 1];
        pair[2] = '\0';
        if (strspn(pair, "0123456789abcdefABCDEF") != 2 || sscanf(pair, "%2x", &v) != 1) {
            fprintf(stderr, "flexlink_device: key file %s: non-hex characters\n", path);
            memset(text, 0, sizeof text);
            return -1;
        }
        key[i] = (uint8_t)v;
    }
    memset(text, 0, sizeof text);
    return 0;
}

/* {"pid", "host", "port"} as JSON, to a temporary name then renamed: a reader sees all or none
 * (flexlink_ros.readiness.write_ready_file's format). */
static int write_ready_file(const char *path, const char *host, unsigned port)
{
    char tmp[4096];
    const char *slash = strrchr(path, '/');
    size_t dir_len = slash == NULL ? 0 : (size_t)(slash - path + 1);
    FILE *f;
    if (strlen(path) + 32 > sizeof tmp) return -1;
    snprintf(tmp, sizeof tmp, "%.*s.%s.%ld.tmp", (int)dir_len, path, path + dir_len, (long)getpid());
    f = fopen(tmp, "w");
    if (f == NULL) return -1;
    fprintf(f, "{\"pid\": %ld, \"host\": \"%s\", \"port\": %u}", (long)getpid(), host, port);
    if (fclose(f) != 0 || rename(tmp, path) != 0) {
        unlink(tmp);
        return -1;
    }
    return 0;
}

static int spawn_rig(board *b, const options *o, double *torque_limit, uint32_t *counts_per_rev)
{
    int down[2], up[2];
    char period[32], q0[32], seed[32], bits[32], start[32];
    const char *argv[24];
    int n = 0;
    uint8_t hello[24];
    if (pipe(down) != 0 || pipe(up) != 0) return -1;
    snprintf(period, sizeof period, "%.17g", o->period);
    snprintf(q0, sizeof q0, "%.17g", o->initial_position);
    snprintf(seed, sizeof seed, "%ld", o->seed);
    snprintf(bits, sizeof bits, "%ld", o->counter_bits);
    snprintf(start, sizeof start, "%ld", o->encoder_start);
    argv[n++] = o->python; argv[n++] = "-m"; argv[n++] = "flexlink_sim.rig_pipe";
    argv[n++] = "--period"; argv[n++] = period;
    argv[n++] = "--initial-position"; argv[n++] = q0;
    argv[n++] = "--seed"; argv[n++] = seed;
    argv[n++] = "--counter-bits"; argv[n++] = bits;
    argv[n++] = "--encoder-start"; argv[n++] = start;
    if (o->params != NULL) { argv[n++] = "--params"; argv[n++] = o->params; }
    if (o->no_sensor_noise) argv[n++] = "--no-sensor-noise";
    argv[n] = NULL;
    b->rig_pid = fork();
    if (b->rig_pid < 0) return -1;
    if (b->rig_pid == 0) {
        dup2(down[0], 0);
        dup2(up[1], 1);
        close(down[0]); close(down[1]); close(up[0]); close(up[1]);
        close(b->sock);
        execvp(argv[0], (char *const *)argv);
        fprintf(stderr, "flexlink_device: cannot start the rig process %s: %s "
                "(give the venv's interpreter with --python)\n", argv[0], strerror(errno));
        _exit(127);
    }
    close(down[0]);
    close(up[1]);
    b->to_rig = down[1];
    b->from_rig = up[0];
    if (read_all(b->from_rig, hello, sizeof hello) != 0 || memcmp(hello, "FLRG", 4) != 0
        || fl_get_u32(hello + 4) != 1u) {
        fprintf(stderr, "flexlink_device: the rig process (%s -m flexlink_sim.rig_pipe) did not "
                "start\n", o->python);
        return -1;
    }
    {
        union { uint64_t u; double d; } v;
        v.u = fl_get_u64(hello + 8);
        *torque_limit = v.d;
    }
    *counts_per_rev = fl_get_u32(hello + 16);
    return 0;
}

static void set_realtime(void)
{
    /* The loop's real-time set-up (flexlink_ros.realtime: FLEXLINK_RT_PRIORITY 1-99 ->
     * SCHED_FIFO), inherited by the rig process. */
    const char *text = getenv("FLEXLINK_RT_PRIORITY");
    long prio;
    struct sched_param sp;
    if (text == NULL || *text == '\0' || parse_long(text, &prio) != 0 || prio <= 0) return;
    if (prio > 99) prio = 99;
    sp.sched_priority = (int)prio;
    if (sched_setscheduler(0, SCHED_FIFO, &sp) != 0) {
        fprintf(stderr, "flexlink_device: SCHED_FIFO %ld refused (%s); running as a normal "
                "process\n", prio, strerror(errno));
    }
}

/* --defect replay-after-restart: the session in a file, as a device that kept it in
 * non-volatile memory would (a raw dump: only this build reads it back). */
static void nvram_path(const options *o, char *path, size_t n)
{
    if (o->nvram != NULL) snprintf(path, n, "%s", o->nvram);
    else snprintf(path, n, "%s.nvram", o->key_file);
}

static void nvram_save(const options *o, const fl_device *dev)
{
    char path[4096];
    fl_saved_session saved;
    FILE *f;
    if (!(o->defects & FL_DEFECT_REPLAY_AFTER_RESTART) || !fl_device_save_session(dev, &saved)) return;
    nvram_path(o, path, sizeof path);
    f = fopen(path, "wb");
    if (f != NULL) {
        fwrite(&saved, sizeof saved, 1, f);
        fclose(f);
    }
}

static void nvram_restore(const options *o, fl_device *dev)
{
    char path[4096];
    fl_saved_session saved;
    FILE *f;
    if (!(o->defects & FL_DEFECT_REPLAY_AFTER_RESTART)) return;
    nvram_path(o, path, sizeof path);
    f = fopen(path, "rb");
    if (f == NULL) return;
    if (fread(&saved, sizeof saved, 1, f) == 1) (void)fl_device_restore_session(dev, &saved);
    fclose(f);
}

static void log_event(FILE *log, const char *json)
{
    if (log != NULL) {
        struct timespec t;
        clock_gettime(CLOCK_MONOTONIC, &t);
        fprintf(log, "{\"t\": %.6f, %s}\n", (double)t.tv_sec + t.tv_nsec * 1e-9, json);
        fflush(log);
    }
}

int main(int argc, char **argv)
{
    static fl_device dev;
    static board b;
    options o;
    char why[512], text[INET_ADDRSTRLEN];
    fl_device_config cfg;
    fl_hal hal;
    struct sockaddr_in addr;
    socklen_t alen = sizeof addr;
    struct in_addr host;
    double rig_limit;
    uint32_t counts_per_rev, sessions_seen, period_us;
    uint64_t next_deadline, stop_at;
    struct sigaction sa;
    FILE *log = NULL;
    int rc = 0, status;

    if (parse_args(argc, argv, &o, why, sizeof why) != 0) return usage(why);
    if (inet_pton(AF_INET, o.allow_host, &host) != 1) return usage("--allow-host must be an IPv4 address");
    if (load_key(o.key_file, cfg.key) != 0) return 2;
    memset(&addr, 0, sizeof addr);
    addr.sin_family = AF_INET;
    addr.sin_port = htons((uint16_t)o.port);
    if (inet_pton(AF_INET, o.bind, &addr.sin_addr) != 1) return usage("--bind must be an IPv4 address");
    b.sock = socket(AF_INET, SOCK_DGRAM, 0);
    if (b.sock < 0 || bind(b.sock, (struct sockaddr *)&addr, sizeof addr) != 0
        || getsockname(b.sock, (struct sockaddr *)&addr, &alen) != 0) {
        fprintf(stderr, "flexlink_device: cannot bind %s:%ld: %s\n", o.bind, o.port, strerror(errno));
        return 2;
    }
    fcntl(b.sock, F_SETFL, O_NONBLOCK);
    b.host_ip = host.s_addr;
    b.urandom = open("/dev/urandom", O_RDONLY);
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);
    set_realtime();
    if (spawn_rig(&b, &o, &rig_limit, &counts_per_rev) != 0) {
        rc = 1;
        goto done;
    }

    cfg.host_ipv4 = ntohl(host.s_addr);
    cfg.torque_limit_nm = (float)(o.torque_limit > 0 ? o.torque_limit : rig_limit);
    cfg.position_limit_rad = (float)o.position_limit;
    cfg.timeout_us = (uint32_t)(o.device_timeout * 1e6 + 0.5);
    cfg.defects = o.defects;
    if (cfg.timeout_us == 0) {   /* --device-timeout 0: udp_emulator's no-timeout defect */
        cfg.timeout_us = 1;
        cfg.defects |= FL_DEFECT_NO_TIMEOUT;
    }
    cfg.home_angle_rad = (float)o.initial_position;
    cfg.counts_per_rev = counts_per_rev;
    cfg.counter_bits = (uint32_t)o.counter_bits;
    hal.ctx = &b;
    hal.now_us = b_now_us;
    hal.read_encoder = b_read_encoder;
    hal.read_strain = b_read_strain;
    hal.write_drive = b_write_drive;
    hal.drive_fault = b_drive_fault;
    hal.random_bytes = b_random;
    hal.send = b_send;
    clock_gettime(CLOCK_MONOTONIC, &b.boot);
    status = fl_device_boot(&dev, &cfg, &hal);
    memset(cfg.key, 0, sizeof cfg.key);
    if (status != 0) {
        fprintf(stderr, "flexlink_device: %s\n", status == -2 ? "no random source (/dev/urandom)"
                : "bad configuration (limits must be finite and > 0)");
        rc = 2;
        goto done;
    }
    nvram_restore(&o, &dev);
    if (o.log != NULL && (log = fopen(o.log, "a")) == NULL) {
        fprintf(stderr, "flexlink_device: cannot open --log %s: %s\n", o.log, strerror(errno));
        rc = 2;
        goto done;
    }
    inet_ntop(AF_INET, &addr.sin_addr, text, sizeof text);
    snprintf(why, sizeof why, "\"event\": \"ready\", \"host\": \"%s\", \"port\": %u", text,
             (unsigned)ntohs(addr.sin_port));
    log_event(log, why);
    printf("flexlink_device listening on %s:%u\n", text, (unsigned)ntohs(addr.sin_port));
    fflush(stdout);
    if (o.ready_file != NULL && write_ready_file(o.ready_file, text, ntohs(addr.sin_port)) != 0) {
        fprintf(stderr, "flexlink_device: cannot write --ready-file %s: %s\n", o.ready_file,
                strerror(errno));
        rc = 2;
        goto done;
    }

    period_us = (uint32_t)(o.period * 1e6 + 0.5);
    next_deadline = b_now_us(&b);
    stop_at = o.stop_after >= 0 ? next_deadline + (uint64_t)(o.stop_after * 1e6) : UINT64_MAX;
    sessions_seen = dev.counters.sessions;
    while (!stop_requested && !b.rig_failed) {
        uint64_t now = b_now_us(&b);
        if (now >= stop_at) break;
        if (now >= next_deadline) {
            /* Every period due by now is integrated (the plant never slows down); the sample
             * seq skips the ones that could not be sent. */
            uint64_t due = 1u + (now - next_deadline) / period_us;
            if (due * period_us > MAX_CATCH_UP_US) {
                next_deadline = now;
                due = 1;
            }
            b.periods = (uint32_t)due;
            fl_device_tick(&dev, (uint32_t)due);
            next_deadline += due * period_us;
            if (dev.counters.sessions != sessions_seen) {
                sessions_seen = dev.counters.sessions;
                nvram_save(&o, &dev);
                snprintf(why, sizeof why, "\"event\": \"session\", \"session\": %lu",
                         (unsigned long)dev.active_session);
                log_event(log, why);
            }
            continue;
        }
        {
            fd_set fds;
            struct timeval tv;
            uint64_t wait = next_deadline - now;
            FD_ZERO(&fds);
            FD_SET(b.sock, &fds);
            tv.tv_sec = (time_t)(wait / 1000000u);
            tv.tv_usec = (suseconds_t)(wait % 1000000u);
            if (select(b.sock + 1, &fds, NULL, NULL, &tv) <= 0) continue;
        }
        for (;;) {
            uint8_t data[2048];
            struct sockaddr_in from;
            socklen_t flen = sizeof from;
            ssize_t n = recvfrom(b.sock, data, sizeof data, 0, (struct sockaddr *)&from, &flen);
            if (n < 0) {
                if (errno == EINTR || errno == ECONNREFUSED) continue;
                break;
            }
            fl_device_receive(&dev, data, (size_t)n, ntohl(from.sin_addr.s_addr), ntohs(from.sin_port));
        }
    }
    if (b.rig_failed) {
        fprintf(stderr, "flexlink_device: the rig process stopped answering\n");
        rc = 1;
    }
    fl_device_halt(&dev);
    snprintf(why, sizeof why, "\"event\": \"stopped\", \"samples\": %lu, \"commands\": %lu, "
             "\"sessions\": %lu, \"hellos\": %lu, \"malformed\": %lu, \"wrong_session\": %lu, "
             "\"unauthenticated\": %lu, \"replayed\": %lu, \"foreign\": %lu",
             (unsigned long)dev.counters.samples, (unsigned long)dev.counters.commands,
             (unsigned long)dev.counters.sessions, (unsigned long)dev.counters.hellos,
             (unsigned long)dev.counters.dropped[FL_MALFORMED],
             (unsigned long)dev.counters.dropped[FL_WRONG_SESSION],
             (unsigned long)dev.counters.dropped[FL_UNAUTHENTICATED],
             (unsigned long)dev.counters.dropped[FL_REPLAYED],
             (unsigned long)dev.counters.dropped[FL_FOREIGN]);
    log_event(log, why);
done:
    if (b.rig_pid > 0) {
        uint8_t quit[12];
        memset(quit, 0, sizeof quit);       /* a step of 0 periods ends the rig process */
        if (!b.rig_failed) (void)write_all(b.to_rig, quit, sizeof quit);
        close(b.to_rig);
        close(b.from_rig);
        waitpid(b.rig_pid, NULL, 0);
    }
    if (log != NULL) fclose(log);
    close(b.sock);
    return rc;
}
