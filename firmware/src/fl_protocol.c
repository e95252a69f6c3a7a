#include "fl_protocol.h"

/* The wire's f32 is IEEE-754 binary32: the library needs a 4-byte float of that format (every
 * C99 target with a hardware or soft FPU this is built for; refused at compile time otherwise). */
typedef char fl_float_is_4_bytes[sizeof(float) == 4 ? 1 : -1];

static const char SESSION_LABEL[] = "flexlink v3 session key";   /* 23 bytes on the wire */

uint16_t fl_get_u16(const uint8_t *p)
{
    return (uint16_t)(p[0] | (p[1] << 8));
}

uint32_t fl_get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16)
         | ((uint32_t)p[3] << 24);
}

uint64_t fl_get_u64(const uint8_t *p)
{
    return (uint64_t)fl_get_u32(p) | ((uint64_t)fl_get_u32(p + 4) << 32);
}

float fl_get_f32(const uint8_t *p)
{
    union { uint32_t u; float f; } v;
    v.u = fl_get_u32(p);
    return v.f;
}

void fl_put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}

void fl_put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}

void fl_put_u64(uint8_t *p, uint64_t v)
{
    fl_put_u32(p, (uint32_t)v);
    fl_put_u32(p + 4, (uint32_t)(v >> 32));
}

void fl_put_f32(uint8_t *p, float f)
{
    union { uint32_t u; float f; } v;
    v.f = f;
    fl_put_u32(p, v.u);
}

int fl_is_finite(float x)
{
    /* NaN fails both comparisons, +-inf the bounds (no libm needed). */
    return x >= -3.4028234663852886e38f && x <= 3.4028234663852886e38f;
}

int fl_seq_forward(uint32_t last, uint32_t next)
{
    uint32_t d = next - last;           /* mod 2^32 */
    return d >= 1u && d <= 0x7fffffffu;
}

int fl_time_forward(uint64_t last, uint64_t next)
{
    return next > last;
}

void fl_mac16(const fl_hmac_key *key, const uint8_t *data, size_t len, uint8_t mac[FL_MAC_SIZE])
{
    uint8_t full[FL_SHA256_DIGEST_SIZE];
    unsigned i;
    fl_hmac_sha256(key, data, len, full);
    for (i = 0; i < FL_MAC_SIZE; ++i) {
        mac[i] = full[i];
    }
    fl_wipe(full, sizeof full);
}

int fl_mac_ok(const fl_hmac_key *key, const uint8_t *packet, size_t len)
{
    uint8_t mac[FL_MAC_SIZE];
    int ok;
    fl_mac16(key, packet, len - FL_MAC_SIZE, mac);
    ok = fl_equal_ct(mac, packet + len - FL_MAC_SIZE, FL_MAC_SIZE);
    fl_wipe(mac, sizeof mac);
    return ok;
}

int fl_frame_ok(const uint8_t *packet, size_t len, size_t size, uint8_t kind)
{
    return len == size && packet[0] == 0x46u && packet[1] == 0x58u && packet[2] == FL_VERSION
        && packet[3] == kind;
}

static void put_header(uint8_t *out, uint8_t kind)
{
    out[0] = 0x46u;
    out[1] = 0x58u;
    out[2] = FL_VERSION;
    out[3] = kind;
}

static void copy(uint8_t *dst, const uint8_t *src, size_t n)
{
    while (n-- > 0) {
        *dst++ = *src++;
    }
}

void fl_session_key(const fl_hmac_key *k, const uint8_t boot_nonce[FL_NONCE_SIZE],
                    uint32_t session, const uint8_t host_nonce[FL_NONCE_SIZE], fl_hmac_key *sk,
                    uint8_t sk_bytes_out[FL_KEY_SIZE])
{
    uint8_t input[sizeof SESSION_LABEL - 1u + 2u * FL_NONCE_SIZE + 4u];
    uint8_t key[FL_SHA256_DIGEST_SIZE];
    size_t n = sizeof SESSION_LABEL - 1u;
    copy(input, (const uint8_t *)SESSION_LABEL, n);
    copy(input + n, boot_nonce, FL_NONCE_SIZE);
    fl_put_u32(input + n + FL_NONCE_SIZE, session);
    copy(input + n + FL_NONCE_SIZE + 4u, host_nonce, FL_NONCE_SIZE);
    fl_hmac_sha256(k, input, sizeof input, key);
    fl_hmac_key_init(sk, key, sizeof key);
    if (sk_bytes_out != NULL) {
        copy(sk_bytes_out, key, sizeof key);
    }
    fl_wipe(key, sizeof key);
}

fl_verdict fl_decode_hello(const fl_hmac_key *k, const uint8_t *packet, size_t len,
                           uint8_t host_nonce[FL_NONCE_SIZE])
{
    if (!fl_frame_ok(packet, len, FL_HELLO_SIZE, FL_KIND_HELLO)) {
        return FL_MALFORMED;
    }
    if (!fl_mac_ok(k, packet, len)) {
        return FL_UNAUTHENTICATED;
    }
    copy(host_nonce, packet + 4, FL_NONCE_SIZE);
    return FL_OK;
}

void fl_encode_hello(const fl_hmac_key *k, const uint8_t host_nonce[FL_NONCE_SIZE],
                     uint8_t out[FL_HELLO_SIZE])
{
    put_header(out, FL_KIND_HELLO);
    copy(out + 4, host_nonce, FL_NONCE_SIZE);
    fl_put_u32(out + 20, 0);
    fl_mac16(k, out, 24, out + 24);
}

void fl_encode_challenge(const fl_hmac_key *k, const fl_challenge *c,
                         uint8_t out[FL_CHALLENGE_SIZE])
{
    put_header(out, FL_KIND_CHALLENGE);
    copy(out + 4, c->boot_nonce, FL_NONCE_SIZE);
    fl_put_u32(out + 20, c->session);
    copy(out + 24, c->host_nonce, FL_NONCE_SIZE);
    fl_put_f32(out + 40, c->torque_limit);
    fl_put_u32(out + 44, c->timeout_us);
    fl_mac16(k, out, 48, out + 48);
}

uint32_t fl_command_session(const uint8_t *packet)
{
    return fl_get_u32(packet + 4);
}

void fl_parse_command(const uint8_t *packet, fl_command *out)
{
    out->session = fl_get_u32(packet + 4);
    out->seq = fl_get_u32(packet + 8);
    out->host_time_us = fl_get_u64(packet + 12);
    out->torque = fl_get_f32(packet + 20);
    out->flags = fl_get_u16(packet + 24);
}

fl_verdict fl_decode_command(const fl_hmac_key *sk, const uint8_t *packet, size_t len,
                             fl_command *out)
{
    if (!fl_frame_ok(packet, len, FL_COMMAND_SIZE, FL_KIND_COMMAND)) {
        return FL_MALFORMED;
    }
    if (!fl_mac_ok(sk, packet, len)) {
        return FL_UNAUTHENTICATED;
    }
    fl_parse_command(packet, out);
    return fl_is_finite(out->torque) ? FL_OK : FL_MALFORMED;
}

void fl_encode_command(const fl_hmac_key *sk, const fl_command *c, uint8_t out[FL_COMMAND_SIZE])
{
    put_header(out, FL_KIND_COMMAND);
    fl_put_u32(out + 4, c->session);
    fl_put_u32(out + 8, c->seq);
    fl_put_u64(out + 12, c->host_time_us);
    fl_put_f32(out + 20, c->torque);
    fl_put_u16(out + 24, c->flags);
    fl_put_u16(out + 26, 0);
    fl_mac16(sk, out, 28, out + 28);
}

void fl_encode_sample(const fl_hmac_key *sk, const fl_sample *s, uint8_t out[FL_SAMPLE_SIZE])
{
    put_header(out, FL_KIND_SAMPLE);
    fl_put_u32(out + 4, s->session);
    fl_put_u32(out + 8, s->seq);
    fl_put_u64(out + 12, s->device_time_us);
    fl_put_u32(out + 20, s->encoder_count);
    fl_put_f32(out + 24, s->strain_volts);
    fl_put_u16(out + 28, s->status);
    fl_put_u16(out + 30, 0);
    fl_put_u32(out + 32, s->last_command_seq);
    fl_put_f32(out + 36, s->applied_torque);
    fl_mac16(sk, out, 40, out + 40);
}
