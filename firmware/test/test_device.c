/* The device's state machine (docs/hardware.md, "The device's state and rules") over a fake
 * board: a settable clock and sensors, and a record of what was written and sent. The host
 * side is played here with fl_protocol's encoders and the contract's rules. */
#include "fl_test.h"
#include "fl_device.h"
#include "tests.h"

#define HOST_IP 0x7f000001u      /* 127.0.0.1 */
#define OTHER_IP 0x7f000002u

typedef struct board {
    uint64_t now;
    uint32_t count;
    int encoder_error, fault, random_fails;
    uint8_t nonce_byte;
    float torque;
    int enable;
    uint8_t sent[64];
    size_t sent_len;
    uint16_t sent_port;
    int sends;
} board;

static uint64_t b_now(void *c) { return ((board *)c)->now; }
static int b_enc(void *c, uint32_t *n) { *n = ((board *)c)->count; return ((board *)c)->encoder_error; }
static int b_strain(void *c, float *v) { (void)c; *v = 0.25f; return 0; }
static void b_drive(void *c, float t, int e) { ((board *)c)->torque = t; ((board *)c)->enable = e; }
static int b_fault(void *c) { return ((board *)c)->fault; }
static int b_random(void *c, uint8_t *out, size_t n)
{
    board *b = (board *)c;
    size_t i;
    for (i = 0; i < n; ++i) out[i] = (uint8_t)(b->nonce_byte + i);
    return b->random_fails;
}
static void b_send(void *c, const uint8_t *d, size_t n, uint16_t port)
{
    board *b = (board *)c;
    memcpy(b->sent, d, n);
    b->sent_len = n;
    b->sent_port = port;
    b->sends += 1;
}

static const uint8_t KEY[32] = {1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16,
                                17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30, 31, 32};

static int boot(fl_device *d, board *b, uint32_t defects)
{
    fl_hal hal;
    fl_device_config cfg;
    hal.ctx = b;
    hal.now_us = b_now; hal.read_encoder = b_enc; hal.read_strain = b_strain;
    hal.write_drive = b_drive; hal.drive_fault = b_fault; hal.random_bytes = b_random;
    hal.send = b_send;
    memcpy(cfg.key, KEY, 32);
    cfg.host_ipv4 = HOST_IP;
    cfg.torque_limit_nm = 10.0f;
    cfg.position_limit_rad = 0.5235988f;
    cfg.timeout_us = 100000u;
    cfg.home_angle_rad = 0.0f;
    cfg.counts_per_rev = 16000u;
    cfg.counter_bits = 32u;
    cfg.defects = defects;
    b->sends = 0;
    return fl_device_boot(d, &cfg, &hal);
}

/* The host's side of one handshake: returns the session number, sk set up. */
static uint32_t handshake(fl_device *d, board *b, fl_hmac_key *sk, uint8_t nonce_byte,
                          uint16_t port, uint8_t boot_nonce_out[16])
{
    fl_hmac_key k;
    uint8_t hello[FL_HELLO_SIZE], host_nonce[16];
    uint32_t session;
    int before = b->sends;
    memset(host_nonce, nonce_byte, 16);
    fl_hmac_key_init(&k, KEY, 32);
    fl_encode_hello(&k, host_nonce, hello);
    CHECK(fl_device_receive(d, hello, sizeof hello, HOST_IP, port) == FL_OK);
    CHECK(b->sends == before + 1 && b->sent_len == FL_CHALLENGE_SIZE && b->sent_port == port);
    CHECK(fl_frame_ok(b->sent, b->sent_len, FL_CHALLENGE_SIZE, FL_KIND_CHALLENGE));
    CHECK(fl_mac_ok(&k, b->sent, b->sent_len));
    CHECK(memcmp(b->sent + 24, host_nonce, 16) == 0);
    CHECK(fl_get_f32(b->sent + 40) == 10.0f && fl_get_u32(b->sent + 44) == 100000u);
    session = fl_get_u32(b->sent + 20);
    if (boot_nonce_out != NULL) memcpy(boot_nonce_out, b->sent + 4, 16);
    fl_session_key(&k, b->sent + 4, session, host_nonce, sk, NULL);
    return session;
}

static fl_verdict command(fl_device *d, const fl_hmac_key *sk, uint32_t session, uint32_t seq,
                          float torque, int enable, uint32_t ip, uint16_t port, uint8_t *copy)
{
    uint8_t pkt[FL_COMMAND_SIZE];
    fl_command c;
    c.session = session; c.seq = seq; c.host_time_us = 0; c.torque = torque;
    c.flags = enable ? FL_COMMAND_ENABLE : 0;
    fl_encode_command(sk, &c, pkt);
    if (copy != NULL) memcpy(copy, pkt, sizeof pkt);
    return fl_device_receive(d, pkt, sizeof pkt, ip, port);
}

/* Tick and parse the sample sent (0 if none was sent). */
static int tick(fl_device *d, board *b, const fl_hmac_key *sk, uint32_t periods, fl_sample *s)
{
    int before = b->sends;
    b->now += 1000u * periods;
    fl_device_tick(d, periods);
    if (b->sends == before) return 0;
    CHECK(b->sent_len == FL_SAMPLE_SIZE && fl_frame_ok(b->sent, 56, 56, FL_KIND_SAMPLE));
    CHECK(fl_mac_ok(sk, b->sent, b->sent_len));
    s->session = fl_get_u32(b->sent + 4);
    s->seq = fl_get_u32(b->sent + 8);
    s->device_time_us = fl_get_u64(b->sent + 12);
    s->encoder_count = fl_get_u32(b->sent + 20);
    s->status = fl_get_u16(b->sent + 28);
    s->last_command_seq = fl_get_u32(b->sent + 32);
    s->applied_torque = fl_get_f32(b->sent + 36);
    return 1;
}

static fl_device dev;   /* static, as on a board */

void test_device_boot(void)
{
    board b;
    fl_sample s;
    fl_hmac_key none;
    memset(&b, 0, sizeof b);
    b.random_fails = 1;
    CHECK(boot(&dev, &b, 0) == -2);     /* no random source: refuses to run */
    b.random_fails = 0;
    b.nonce_byte = 0x40;
    CHECK(boot(&dev, &b, 0) == 0);
    CHECK(dev.boot_nonce[0] == 0x40 && dev.boot_nonce[15] == 0x4f);
    CHECK(b.torque == 0.0f && !b.enable);
    fl_hmac_key_init(&none, KEY, 32);
    CHECK(tick(&dev, &b, &none, 1, &s) == 0);   /* nothing sent before a session */
    CHECK(!b.enable);
}

void test_device_session(void)
{
    /* handshake -> first command activates; samples to its port, seq 1, 2, ...; the torque
     * follows the command; replays and the 2^31 jump refused; time strictly forward. */
    board b;
    fl_hmac_key sk;
    fl_sample s;
    uint32_t n;
    uint8_t rec[FL_COMMAND_SIZE];
    memset(&b, 0, sizeof b);
    b.now = 1000000u;
    b.nonce_byte = 0x10;
    CHECK(boot(&dev, &b, 0) == 0);
    n = handshake(&dev, &b, &sk, 0x55, 5000, NULL);
    CHECK(n == 1u);
    CHECK(tick(&dev, &b, &sk, 1, &s) == 0);        /* pending is not active yet */
    CHECK(command(&dev, &sk, n, 1, 0.0f, 0, HOST_IP, 5001, rec) == FL_OK);
    CHECK(tick(&dev, &b, &sk, 1, &s) == 1);
    CHECK(b.sent_port == 5001 && s.session == 1u && s.seq == 1u && s.last_command_seq == 1u);
    CHECK(s.applied_torque == 0.0f && s.status == 0);
    CHECK(command(&dev, &sk, n, 2, 1.5f, 1, HOST_IP, 5001, NULL) == FL_OK);
    CHECK(tick(&dev, &b, &sk, 1, &s) == 1);
    CHECK(s.seq == 2u && s.applied_torque == 1.5f && s.status == FL_STATUS_DRIVE_ENABLED);
    CHECK(b.torque == 1.5f && b.enable);
    CHECK(fl_device_receive(&dev, rec, sizeof rec, HOST_IP, 5001) == FL_REPLAYED);
    CHECK(command(&dev, &sk, n, 2, 0.0f, 0, HOST_IP, 5001, NULL) == FL_REPLAYED);
    CHECK(command(&dev, &sk, n, 2u + 0x80000000u, 0.0f, 0, HOST_IP, 5001, NULL) == FL_REPLAYED);
    CHECK(command(&dev, &sk, n, 1u + 0x80000000u, 0.0f, 0, HOST_IP, 5001, NULL) == FL_OK);
    CHECK(tick(&dev, &b, &sk, 3, &s) == 1);        /* two periods missed: seq skips them */
    CHECK(s.seq == 5u && s.last_command_seq == 0x80000001u);
    b.now -= 10000u;                               /* a clock that went back: still forward */
    {
        uint64_t before = s.device_time_us;
        CHECK(tick(&dev, &b, &sk, 1, &s) == 1 && s.device_time_us == before + 1u);
    }
}

void test_device_refusals(void)
{
    /* another address (hello or command), bad MAC, unknown session, malformed: dropped and
     * nothing answered; a refused datagram from another port does not move the stream. */
    board b;
    fl_hmac_key sk, k;
    fl_sample s;
    uint8_t pkt[FL_COMMAND_SIZE], hello[FL_HELLO_SIZE], nonce[16];
    uint32_t n;
    int sends;
    memset(&b, 0, sizeof b);
    CHECK(boot(&dev, &b, 0) == 0);
    fl_hmac_key_init(&k, KEY, 32);
    memset(nonce, 7, 16);
    fl_encode_hello(&k, nonce, hello);
    CHECK(fl_device_receive(&dev, hello, sizeof hello, OTHER_IP, 6000) == FL_FOREIGN);
    CHECK(b.sends == 0);
    n = handshake(&dev, &b, &sk, 0x66, 6000, NULL);
    CHECK(command(&dev, &sk, n, 1, 0.0f, 0, OTHER_IP, 6000, NULL) == FL_FOREIGN);
    CHECK(command(&dev, &sk, n + 1u, 1, 0.0f, 0, HOST_IP, 6000, NULL) == FL_WRONG_SESSION);
    CHECK(command(&dev, &sk, n, 1, 1.0f, 1, HOST_IP, 6000, pkt) == FL_OK);
    sends = b.sends;
    pkt[43] ^= 1u;
    CHECK(fl_device_receive(&dev, pkt, sizeof pkt, HOST_IP, 7000) == FL_UNAUTHENTICATED);
    CHECK(fl_device_receive(&dev, pkt, 43, HOST_IP, 7000) == FL_MALFORMED);
    {
        fl_command c;
        float zero = 0.0f;
        c.session = n; c.seq = 2; c.host_time_us = 0; c.torque = zero / zero; c.flags = 1;
        fl_encode_command(&sk, &c, pkt);
        CHECK(fl_device_receive(&dev, pkt, sizeof pkt, HOST_IP, 7000) == FL_MALFORMED);
    }
    CHECK(b.sends == sends);
    CHECK(tick(&dev, &b, &sk, 1, &s) == 1 && b.sent_port == 6000 && s.last_command_seq == 1u);
    CHECK(dev.counters.dropped[FL_FOREIGN] == 2u && dev.counters.dropped[FL_MALFORMED] == 2u);
}

void test_device_new_session_and_restart(void)
{
    /* A second hello opens session 2 while session 1 streams on; its first command switches,
     * the sample seq restarts and session 1's commands are refused. Then a reboot: a new boot
     * nonce, and the recording of boot 1 (its hello and its first commands) applies nothing. */
    board b;
    fl_hmac_key sk1, sk2, k;
    fl_sample s;
    uint8_t rec_hello[FL_HELLO_SIZE], rec_cmd1[FL_COMMAND_SIZE], rec_cmd2[FL_COMMAND_SIZE];
    uint8_t nonce1[16], host_nonce[16];
    uint32_t n1, n2;
    memset(&b, 0, sizeof b);
    b.nonce_byte = 0x20;
    CHECK(boot(&dev, &b, 0) == 0);
    n1 = handshake(&dev, &b, &sk1, 0x77, 8000, nonce1);
    CHECK(command(&dev, &sk1, n1, 1, 0.0f, 0, HOST_IP, 8000, rec_cmd1) == FL_OK);
    CHECK(command(&dev, &sk1, n1, 2, 2.0f, 1, HOST_IP, 8000, rec_cmd2) == FL_OK);
    CHECK(tick(&dev, &b, &sk1, 1, &s) == 1 && s.seq == 1u);
    CHECK(tick(&dev, &b, &sk1, 1, &s) == 1 && s.seq == 2u);
    n2 = handshake(&dev, &b, &sk2, 0x78, 8100, NULL);
    CHECK(n2 == 2u);
    CHECK(tick(&dev, &b, &sk1, 1, &s) == 1 && s.session == n1 && s.seq == 3u);
    CHECK(command(&dev, &sk2, n2, 1, 0.0f, 0, HOST_IP, 8100, NULL) == FL_OK);
    CHECK(tick(&dev, &b, &sk2, 1, &s) == 1 && s.session == n2 && s.seq == 1u);
    CHECK(b.sent_port == 8100 && s.applied_torque == 0.0f);
    CHECK(command(&dev, &sk1, n1, 3, 2.0f, 1, HOST_IP, 8000, NULL) == FL_WRONG_SESSION);
    /* the reboot, and a replay of boot 1's traffic */
    b.nonce_byte = 0x90;
    CHECK(boot(&dev, &b, 0) == 0);
    memset(host_nonce, 0x77, 16);
    fl_hmac_key_init(&k, KEY, 32);
    fl_encode_hello(&k, host_nonce, rec_hello);
    CHECK(fl_device_receive(&dev, rec_hello, sizeof rec_hello, HOST_IP, 8000) == FL_OK);
    CHECK(memcmp(b.sent + 4, nonce1, 16) != 0);
    CHECK(fl_get_u32(b.sent + 20) == 1u);          /* the same session number as boot 1's */
    CHECK(fl_device_receive(&dev, rec_cmd1, sizeof rec_cmd1, HOST_IP, 8000) == FL_UNAUTHENTICATED);
    CHECK(fl_device_receive(&dev, rec_cmd2, sizeof rec_cmd2, HOST_IP, 8000) == FL_UNAUTHENTICATED);
    CHECK(tick(&dev, &b, &sk1, 1, &s) == 0 && !b.enable && b.torque == 0.0f);
    /* with the no-restart-detection defect the same replay of a recording takes the drive */
    CHECK(boot(&dev, &b, FL_DEFECT_NO_RESTART_DETECTION) == 0);
    n1 = handshake(&dev, &b, &sk1, 0x77, 8000, NULL);
    CHECK(command(&dev, &sk1, n1, 1, 2.0f, 1, HOST_IP, 8000, rec_cmd1) == FL_OK);
    CHECK(boot(&dev, &b, FL_DEFECT_NO_RESTART_DETECTION) == 0);
    CHECK(fl_device_receive(&dev, rec_hello, sizeof rec_hello, HOST_IP, 8000) == FL_OK);
    CHECK(fl_device_receive(&dev, rec_cmd1, sizeof rec_cmd1, HOST_IP, 8000) == FL_OK);
    CHECK(tick(&dev, &b, &sk1, 1, &s) == 1 && b.enable && b.torque == 2.0f);
}

void test_device_hello_exhausted(void)
{
    board b;
    fl_hmac_key k;
    uint8_t hello[FL_HELLO_SIZE], nonce[16];
    memset(&b, 0, sizeof b);
    CHECK(boot(&dev, &b, 0) == 0);
    dev.handshakes = 0xffffffffu;
    memset(nonce, 1, 16);
    fl_hmac_key_init(&k, KEY, 32);
    fl_encode_hello(&k, nonce, hello);
    CHECK(fl_device_receive(&dev, hello, sizeof hello, HOST_IP, 1) == FL_EXHAUSTED);
    CHECK(b.sends == 0);
}

void test_device_limits_in_samples(void)
{
    /* The clamp (12.5 -> 10 N m, TORQUE_SATURATED, the vector sample's 0x21), the position
     * limit on the device's own angle (count since boot), an encoder error and a drive fault
     * shown in the same sample with zero torque, and the timeout at 100 ms of device time. */
    board b;
    fl_hmac_key sk;
    fl_sample s;
    uint32_t n, seq = 1;
    memset(&b, 0, sizeof b);
    CHECK(boot(&dev, &b, 0) == 0);
    n = handshake(&dev, &b, &sk, 0x11, 9000, NULL);
    CHECK(command(&dev, &sk, n, seq++, 12.5f, 1, HOST_IP, 9000, NULL) == FL_OK);
    CHECK(tick(&dev, &b, &sk, 1, &s) == 1);
    CHECK(s.applied_torque == 10.0f && s.status == 0x21u && b.torque == 10.0f);
    b.count = 1400u;     /* 31.5 deg: beyond the 30 deg limit */
    CHECK(tick(&dev, &b, &sk, 1, &s) == 1 && s.encoder_count == 1400u);  /* angle read now */
    CHECK(tick(&dev, &b, &sk, 1, &s) == 1);
    CHECK(s.applied_torque == 0.0f && (s.status & FL_STATUS_POSITION_LIMIT));
    CHECK(command(&dev, &sk, n, seq++, -3.0f, 1, HOST_IP, 9000, NULL) == FL_OK);
    CHECK(tick(&dev, &b, &sk, 1, &s) == 1 && s.applied_torque == -3.0f);   /* pulls back */
    b.count = (uint32_t)-1400;
    CHECK(tick(&dev, &b, &sk, 1, &s) == 1);
    CHECK(tick(&dev, &b, &sk, 1, &s) == 1 && s.applied_torque == 0.0f
          && (s.status & FL_STATUS_POSITION_LIMIT));
    b.count = 0;
    CHECK(tick(&dev, &b, &sk, 1, &s) == 1);
    b.encoder_error = 1;
    CHECK(command(&dev, &sk, n, seq++, 1.0f, 1, HOST_IP, 9000, NULL) == FL_OK);
    CHECK(tick(&dev, &b, &sk, 1, &s) == 1);
    CHECK(s.status == FL_STATUS_ENCODER_ERROR && s.applied_torque == 0.0f && !b.enable);
    b.encoder_error = 0;
    CHECK(tick(&dev, &b, &sk, 1, &s) == 1);
    CHECK(s.status == 0 && s.applied_torque == 0.0f);   /* off until a new ENABLE */
    b.fault = 1;
    CHECK(command(&dev, &sk, n, seq++, 1.0f, 1, HOST_IP, 9000, NULL) == FL_OK);
    CHECK(tick(&dev, &b, &sk, 1, &s) == 1);
    CHECK(s.status == FL_STATUS_DRIVE_FAULT && s.applied_torque == 0.0f && !b.enable);
    b.fault = 0;
    CHECK(command(&dev, &sk, n, seq++, 1.0f, 1, HOST_IP, 9000, NULL) == FL_OK);
    CHECK(tick(&dev, &b, &sk, 1, &s) == 1 && s.applied_torque == 1.0f);
    /* commands stop: 100 ms after the last one it still holds, at 101 ms it is off */
    b.now += 98000u;     /* the command came 1 ms ago; this tick adds 1 ms: 100 ms after it */
    CHECK(tick(&dev, &b, &sk, 1, &s) == 1 && s.applied_torque == 1.0f);
    CHECK(tick(&dev, &b, &sk, 1, &s) == 1);
    CHECK(s.applied_torque == 0.0f && s.status == FL_STATUS_COMMAND_TIMEOUT && !b.enable);
}

void test_device_defects(void)
{
    /* Each protocol defect lets through exactly what it says (the checker must catch each). */
    board b;
    fl_hmac_key sk;
    fl_sample s;
    uint8_t pkt[FL_COMMAND_SIZE];
    uint32_t n;
    memset(&b, 0, sizeof b);
    CHECK(boot(&dev, &b, FL_DEFECT_ANY_ADDRESS) == 0);
    n = handshake(&dev, &b, &sk, 0x12, 9100, NULL);
    CHECK(command(&dev, &sk, n, 1, 0.0f, 0, OTHER_IP, 9100, NULL) == FL_OK);
    CHECK(boot(&dev, &b, FL_DEFECT_ACCEPT_REPLAY) == 0);
    n = handshake(&dev, &b, &sk, 0x12, 9100, NULL);
    CHECK(command(&dev, &sk, n, 5, 0.0f, 0, HOST_IP, 9100, NULL) == FL_OK);
    CHECK(command(&dev, &sk, n, 5, 0.0f, 0, HOST_IP, 9100, NULL) == FL_OK);
    CHECK(boot(&dev, &b, FL_DEFECT_ACCEPT_BAD_MAC) == 0);
    n = handshake(&dev, &b, &sk, 0x12, 9100, NULL);
    CHECK(command(&dev, &sk, n, 1, 0.0f, 0, HOST_IP, 9100, pkt) == FL_OK);
    pkt[8] = 2;          /* seq 2, MAC not redone */
    CHECK(fl_device_receive(&dev, pkt, sizeof pkt, HOST_IP, 9100) == FL_OK);
    CHECK(boot(&dev, &b, FL_DEFECT_STREAM_TO_SENDER) == 0);
    n = handshake(&dev, &b, &sk, 0x12, 9100, NULL);
    CHECK(command(&dev, &sk, n, 1, 0.0f, 0, HOST_IP, 9100, pkt) == FL_OK);
    pkt[43] ^= 1u;
    CHECK(fl_device_receive(&dev, pkt, sizeof pkt, HOST_IP, 9200) == FL_UNAUTHENTICATED);
    CHECK(tick(&dev, &b, &sk, 1, &s) == 1 && b.sent_port == 9200);
    CHECK(boot(&dev, &b, FL_DEFECT_NO_RESTART_DETECTION) == 0);
    CHECK(dev.boot_nonce[0] == 0 && dev.boot_nonce[15] == 0);
    /* the saved session: refused without the defect, replayable with it */
    {
        fl_saved_session saved;
        uint8_t rec[FL_COMMAND_SIZE];
        CHECK(boot(&dev, &b, 0) == 0);
        CHECK(fl_device_save_session(&dev, &saved) == 0);
        n = handshake(&dev, &b, &sk, 0x13, 9300, NULL);
        CHECK(command(&dev, &sk, n, 1, 3.0f, 1, HOST_IP, 9300, rec) == FL_OK);
        CHECK(fl_device_save_session(&dev, &saved) == 1 && saved.number == n);
        CHECK(boot(&dev, &b, 0) == 0);
        CHECK(fl_device_restore_session(&dev, &saved) == -1);
        CHECK(fl_device_receive(&dev, rec, sizeof rec, HOST_IP, 9300) == FL_WRONG_SESSION);
        CHECK(boot(&dev, &b, FL_DEFECT_REPLAY_AFTER_RESTART) == 0);
        CHECK(fl_device_restore_session(&dev, &saved) == 0);
        CHECK(fl_device_receive(&dev, rec, sizeof rec, HOST_IP, 9300) == FL_OK);
        CHECK(tick(&dev, &b, &sk, 1, &s) == 1 && s.applied_torque == 3.0f);
    }
}
