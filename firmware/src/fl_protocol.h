/* Protocol v3's packets (docs/hardware.md, "The device protocol (version 3)"): layouts, MACs,
 * the session key and the window rule. Pure functions over byte buffers; no state. */
#ifndef FL_PROTOCOL_H
#define FL_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>
#include "fl_sha256.h"

#define FL_VERSION 3u
#define FL_KIND_SAMPLE 1u
#define FL_KIND_COMMAND 2u
#define FL_KIND_HELLO 3u
#define FL_KIND_CHALLENGE 4u
#define FL_KEY_SIZE 32u
#define FL_NONCE_SIZE 16u
#define FL_MAC_SIZE 16u          /* HMAC-SHA256 truncated to its first 16 bytes */
#define FL_HELLO_SIZE 40u
#define FL_CHALLENGE_SIZE 64u
#define FL_COMMAND_SIZE 44u
#define FL_SAMPLE_SIZE 56u
#define FL_COMMAND_ENABLE 1u

typedef struct fl_command {
    uint32_t session;
    uint32_t seq;
    uint64_t host_time_us;
    float torque;
    uint16_t flags;
} fl_command;

typedef struct fl_sample {
    uint32_t session;
    uint32_t seq;
    uint64_t device_time_us;
    uint32_t encoder_count;
    float strain_volts;
    uint16_t status;
    uint32_t last_command_seq;
    float applied_torque;
} fl_sample;

typedef struct fl_challenge {
    uint8_t boot_nonce[FL_NONCE_SIZE];
    uint32_t session;
    uint8_t host_nonce[FL_NONCE_SIZE];
    float torque_limit;
    uint32_t timeout_us;
} fl_challenge;

/* Why a datagram was dropped (FL_OK: it was not). */
typedef enum fl_verdict {
    FL_OK = 0,
    FL_MALFORMED,        /* size, magic, version, kind, or a non-finite float */
    FL_WRONG_SESSION,    /* a session the receiver holds no key for */
    FL_UNAUTHENTICATED,  /* the MAC does not match */
    FL_REPLAYED,         /* the seq rule failed */
    FL_FOREIGN,          /* not from the configured host address */
    FL_EXHAUSTED,        /* a hello after the last handshake number of this boot */
    FL_VERDICT_COUNT
} fl_verdict;

/* Little-endian field access (the wire order, whatever the CPU's). */
uint16_t fl_get_u16(const uint8_t *p);
uint32_t fl_get_u32(const uint8_t *p);
uint64_t fl_get_u64(const uint8_t *p);
float fl_get_f32(const uint8_t *p);
void fl_put_u16(uint8_t *p, uint16_t v);
void fl_put_u32(uint8_t *p, uint32_t v);
void fl_put_u64(uint8_t *p, uint64_t v);
void fl_put_f32(uint8_t *p, float v);
int fl_is_finite(float x);

/* 1 if (new - last) mod 2^32 is in [1, 2^31 - 1]: strictly forward, a jump of exactly 2^31
 * refused. The device's command rule and the host's sample rule. */
int fl_seq_forward(uint32_t last, uint32_t next);
/* 1 if next > last (device time strictly forward). */
int fl_time_forward(uint64_t last, uint64_t next);

/* mac[0..15] = HMAC(key, data)[0..15]. */
void fl_mac16(const fl_hmac_key *key, const uint8_t *data, size_t len, uint8_t mac[FL_MAC_SIZE]);
/* 1 if the last 16 bytes of packet[0..len) are the MAC of the bytes before (constant time). */
int fl_mac_ok(const fl_hmac_key *key, const uint8_t *packet, size_t len);
/* The header check: size, magic "FX", version 3, kind. 1 if it passes. */
int fl_frame_ok(const uint8_t *packet, size_t len, size_t size, uint8_t kind);

/* SK = HMAC(K, "flexlink v3 session key" || boot_nonce || session (u32 LE) || host_nonce),
 * returned as the HMAC state keyed with it (the 32 key bytes are wiped). */
void fl_session_key(const fl_hmac_key *k, const uint8_t boot_nonce[FL_NONCE_SIZE],
                    uint32_t session, const uint8_t host_nonce[FL_NONCE_SIZE], fl_hmac_key *sk,
                    uint8_t sk_bytes_out[FL_KEY_SIZE]);

/* Hello (host -> device): FL_OK and the host nonce, or why not. */
fl_verdict fl_decode_hello(const fl_hmac_key *k, const uint8_t *packet, size_t len,
                           uint8_t host_nonce[FL_NONCE_SIZE]);
void fl_encode_hello(const fl_hmac_key *k, const uint8_t host_nonce[FL_NONCE_SIZE],
                     uint8_t out[FL_HELLO_SIZE]);
void fl_encode_challenge(const fl_hmac_key *k, const fl_challenge *c,
                         uint8_t out[FL_CHALLENGE_SIZE]);
/* A command's session field (after fl_frame_ok), to pick the key its MAC is checked with. */
uint32_t fl_command_session(const uint8_t *packet);
/* The fields of a framed command, without its MAC checked (fl_decode_command checks it). */
void fl_parse_command(const uint8_t *packet, fl_command *out);
/* Command (host -> device) under session key sk: MAC, then a finite torque. */
fl_verdict fl_decode_command(const fl_hmac_key *sk, const uint8_t *packet, size_t len,
                             fl_command *out);
void fl_encode_command(const fl_hmac_key *sk, const fl_command *c, uint8_t out[FL_COMMAND_SIZE]);
void fl_encode_sample(const fl_hmac_key *sk, const fl_sample *s, uint8_t out[FL_SAMPLE_SIZE]);

#endif
