/* The device side of protocol v3: docs/hardware.md, "The device's state and rules". */
#include "fl_device.h"

/* 2 pi in single precision, for the encoder's angle. */
#define FL_TWO_PI 6.2831853f

int fl_device_boot(fl_device *dev, const fl_device_config *cfg, const fl_hal *hal)
{
    fl_safety_config sc;
    unsigned i;
    if (hal == NULL || hal->now_us == NULL || hal->read_encoder == NULL
        || hal->read_strain == NULL || hal->write_drive == NULL || hal->drive_fault == NULL
        || hal->random_bytes == NULL || hal->send == NULL || cfg->counts_per_rev == 0u
        || cfg->counter_bits < 8u || cfg->counter_bits > 32u || !fl_is_finite(cfg->home_angle_rad)) {
        return -1;
    }
    sc.torque_limit_nm = cfg->torque_limit_nm;
    sc.position_limit_rad = cfg->position_limit_rad;
    sc.timeout_us = cfg->timeout_us;
    sc.defects = cfg->defects;
    if (fl_safety_init(&dev->safety, &sc) != 0) {
        return -1;
    }
    dev->cfg = *cfg;
    dev->hal = *hal;
    fl_hmac_key_init(&dev->k, cfg->key, FL_KEY_SIZE);
    fl_wipe(dev->cfg.key, sizeof dev->cfg.key);
    dev->handshakes = 0;
    dev->has_pending = 0;
    dev->pending_session = 0;
    dev->has_active = 0;
    dev->active_session = 0;
    dev->last_command_seq = 0;
    dev->next_sample_seq = 1;
    dev->sample_port = 0;
    dev->last_sample_us = 0;
    dev->sent_sample = 0;
    dev->encoder_error = 0;
    dev->position_rad = cfg->home_angle_rad;
    for (i = 0; i < FL_VERDICT_COUNT; ++i) {
        dev->counters.dropped[i] = 0;
    }
    dev->counters.hellos = dev->counters.sessions = dev->counters.commands = 0;
    dev->counters.samples = 0;
    dev->hal.write_drive(dev->hal.ctx, 0.0f, 0);
    if (cfg->defects & FL_DEFECT_NO_RESTART_DETECTION) {
        for (i = 0; i < FL_NONCE_SIZE; ++i) {
            dev->boot_nonce[i] = 0;
        }
    } else if (dev->hal.random_bytes(dev->hal.ctx, dev->boot_nonce, FL_NONCE_SIZE) != 0) {
        return -2;
    }
    return 0;
}

static fl_verdict drop(fl_device *dev, fl_verdict why)
{
    dev->counters.dropped[why] += 1u;
    return why;
}

static fl_verdict on_hello(fl_device *dev, const uint8_t *data, size_t len, uint16_t src_port)
{
    uint8_t host_nonce[FL_NONCE_SIZE];
    uint8_t out[FL_CHALLENGE_SIZE];
    fl_challenge c;
    unsigned i;
    fl_verdict v = fl_decode_hello(&dev->k, data, len, host_nonce);
    if (v != FL_OK) {
        return drop(dev, v);
    }
    if (dev->handshakes == 0xffffffffu) {
        return drop(dev, FL_EXHAUSTED);   /* never reuse a session number within a boot */
    }
    dev->handshakes += 1u;
    /* A new pending handshake replaces the old one; the active session goes on. */
    dev->pending_session = dev->handshakes;
    fl_session_key(&dev->k, dev->boot_nonce, dev->pending_session, host_nonce,
                   &dev->pending_sk, NULL);
    dev->has_pending = 1;
    for (i = 0; i < FL_NONCE_SIZE; ++i) {
        c.boot_nonce[i] = dev->boot_nonce[i];
        c.host_nonce[i] = host_nonce[i];
    }
    c.session = dev->pending_session;
    c.torque_limit = dev->cfg.torque_limit_nm;
    c.timeout_us = dev->cfg.timeout_us;
    fl_encode_challenge(&dev->k, &c, out);
    dev->hal.send(dev->hal.ctx, out, sizeof out, src_port);
    dev->counters.hellos += 1u;
    return FL_OK;
}

static fl_verdict on_command(fl_device *dev, const uint8_t *data, size_t len, uint16_t src_port)
{
    uint32_t session = fl_command_session(data);
    const fl_hmac_key *sk;
    uint32_t last;
    int activates;
    fl_command cmd;
    fl_verdict v;
    if (dev->has_pending && session == dev->pending_session) {
        sk = &dev->pending_sk;
        last = 0;
        activates = 1;
    } else if (dev->has_active && session == dev->active_session) {
        sk = &dev->active_sk;
        last = dev->last_command_seq;
        activates = 0;
    } else {
        return drop(dev, FL_WRONG_SESSION);
    }
    if (dev->cfg.defects & FL_DEFECT_ACCEPT_BAD_MAC) {
        fl_parse_command(data, &cmd);
        v = fl_is_finite(cmd.torque) ? FL_OK : FL_MALFORMED;
    } else {
        v = fl_decode_command(sk, data, len, &cmd);
    }
    if (v != FL_OK) {
        return drop(dev, v);
    }
    if (!fl_seq_forward(last, cmd.seq) && !(dev->cfg.defects & FL_DEFECT_ACCEPT_REPLAY)) {
        return drop(dev, FL_REPLAYED);
    }
    if (activates) {
        /* The pending handshake becomes the session; the old one is forgotten. */
        dev->active_sk = dev->pending_sk;
        dev->active_session = dev->pending_session;
        dev->has_active = 1;
        dev->has_pending = 0;
        fl_wipe(&dev->pending_sk, sizeof dev->pending_sk);
        dev->sent_sample = 0;
        dev->counters.sessions += 1u;
    }
    dev->last_command_seq = cmd.seq;
    dev->sample_port = src_port;
    fl_safety_command(&dev->safety, dev->hal.now_us(dev->hal.ctx), cmd.torque,
                      (cmd.flags & FL_COMMAND_ENABLE) != 0u);
    dev->counters.commands += 1u;
    return FL_OK;
}

fl_verdict fl_device_receive(fl_device *dev, const uint8_t *data, size_t len, uint32_t src_ipv4,
                             uint16_t src_port)
{
    /* Nothing from another address is looked at, answered or applied. */
    if (src_ipv4 != dev->cfg.host_ipv4 && !(dev->cfg.defects & FL_DEFECT_ANY_ADDRESS)) {
        return drop(dev, FL_FOREIGN);
    }
    if (dev->cfg.defects & FL_DEFECT_STREAM_TO_SENDER) {
        dev->sample_port = src_port;
    }
    if (fl_frame_ok(data, len, FL_HELLO_SIZE, FL_KIND_HELLO)) {
        return on_hello(dev, data, len, src_port);
    }
    if (fl_frame_ok(data, len, FL_COMMAND_SIZE, FL_KIND_COMMAND)) {
        return on_command(dev, data, len, src_port);
    }
    return drop(dev, FL_MALFORMED);
}

/* The encoder count as an angle: the count since boot (sign-extended from the counter width)
 * scaled, plus the home angle. */
static float angle_of(const fl_device *dev, uint32_t count)
{
    uint32_t bits = dev->cfg.counter_bits;
    int64_t delta;
    if (bits < 32u) {
        uint32_t mask = (1u << bits) - 1u;
        uint32_t half = 1u << (bits - 1u);
        count &= mask;
        delta = count >= half ? (int64_t)count - (int64_t)(mask + 1u) : (int64_t)count;
    } else {
        delta = count >= 0x80000000u ? (int64_t)count - 4294967296 : (int64_t)count;
    }
    return dev->cfg.home_angle_rad
         + (float)((double)delta * (double)FL_TWO_PI / (double)dev->cfg.counts_per_rev);
}

void fl_device_tick(fl_device *dev, uint32_t periods)
{
    fl_safety_inputs in;
    fl_safety_output out;
    fl_sample s;
    uint32_t count = 0;
    float volts = 0.0f;
    int strain;
    uint8_t packet[FL_SAMPLE_SIZE];

    /* 1. The period's decision, on the angle read at the previous instant, written at once. */
    in.now_us = dev->hal.now_us(dev->hal.ctx);
    in.position_rad = dev->position_rad;
    in.encoder_error = dev->encoder_error;
    in.drive_fault = dev->hal.drive_fault(dev->hal.ctx) != 0;
    out = fl_safety_step(&dev->safety, &in);
    dev->hal.write_drive(dev->hal.ctx, out.torque_nm, out.drive_enable);
    /* 2. The sensors at this sample instant. */
    dev->encoder_error = dev->hal.read_encoder(dev->hal.ctx, &count) != 0;
    if (dev->encoder_error) {
        /* The angle is unknown from now on: off at once, not one period later. */
        dev->hal.write_drive(dev->hal.ctx, 0.0f, 0);
        fl_safety_disable(&dev->safety);
        out.torque_nm = 0.0f;
        out.drive_enable = 0;
        out.status = (uint16_t)((out.status & ~(FL_STATUS_DRIVE_ENABLED | FL_STATUS_TORQUE_SATURATED
                                                | FL_STATUS_POSITION_LIMIT))
                                | FL_STATUS_ENCODER_ERROR);
    } else {
        /* The status is of this instant: the previous read's error (which kept the torque
         * at zero this period) is over. */
        out.status = (uint16_t)(out.status & ~FL_STATUS_ENCODER_ERROR);
        dev->position_rad = angle_of(dev, count);
    }
    strain = dev->hal.read_strain(dev->hal.ctx, &volts);
    if (strain != 0) {
        out.status |= FL_STATUS_ADC_OVERRANGE;
        if (strain < 0 || !fl_is_finite(volts)) {
            volts = 0.0f;
        }
    }
    if (!dev->has_active) {
        return;               /* nothing is sent before a session is active */
    }
    /* 3. The sample: seq +1 per period since the session began, time strictly forward. */
    s.session = dev->active_session;
    s.seq = dev->sent_sample ? dev->next_sample_seq + (periods > 0u ? periods - 1u : 0u) : 1u;
    dev->next_sample_seq = s.seq + 1u;
    s.device_time_us = fl_time_forward(dev->last_sample_us, in.now_us) ? in.now_us
                                                                       : dev->last_sample_us + 1u;
    dev->last_sample_us = s.device_time_us;
    dev->sent_sample = 1;
    s.encoder_count = count;
    s.strain_volts = volts;
    s.status = out.status;
    s.last_command_seq = dev->last_command_seq;
    s.applied_torque = out.torque_nm;
    fl_encode_sample(&dev->active_sk, &s, packet);
    dev->hal.send(dev->hal.ctx, packet, sizeof packet, dev->sample_port);
    dev->counters.samples += 1u;
}

int fl_device_save_session(const fl_device *dev, fl_saved_session *out)
{
    if (!dev->has_active) {
        return 0;
    }
    out->number = dev->active_session;
    out->port = dev->sample_port;
    out->sk = dev->active_sk;
    return 1;
}

int fl_device_restore_session(fl_device *dev, const fl_saved_session *saved)
{
    if (!(dev->cfg.defects & FL_DEFECT_REPLAY_AFTER_RESTART)) {
        return -1;
    }
    dev->active_session = saved->number;
    dev->active_sk = saved->sk;
    dev->sample_port = saved->port;
    dev->has_active = 1;
    dev->last_command_seq = 0;
    dev->sent_sample = 0;
    return 0;
}

void fl_device_halt(fl_device *dev)
{
    fl_safety_stop(&dev->safety);
    dev->hal.write_drive(dev->hal.ctx, 0.0f, 0);
}
