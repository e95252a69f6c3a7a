/* SHA-256 (FIPS 180-4, section 6.2) and HMAC-SHA256 (RFC 2104 with SHA-256).
 *
 * Written for the flexlink reference device from the two standards; no heap, no OS calls, no
 * table beyond the 64 round constants (256 bytes of read-only data). A context is 108 bytes
 * (SHA-256) or 216 bytes (HMAC: the inner and outer key states kept, so a packet costs two
 * compressions of its own plus two for the MAC's outer hash, never the key again).
 */
#ifndef FL_SHA256_H
#define FL_SHA256_H

#include <stddef.h>
#include <stdint.h>

#define FL_SHA256_BLOCK_SIZE 64u
#define FL_SHA256_DIGEST_SIZE 32u

typedef struct fl_sha256_ctx {
    uint32_t h[8];                        /* the intermediate hash value H(i) */
    uint64_t length_bytes;                /* message bytes hashed so far */
    uint8_t block[FL_SHA256_BLOCK_SIZE];  /* the partial block not yet compressed */
    uint32_t fill;                        /* bytes used in block */
} fl_sha256_ctx;

void fl_sha256_init(fl_sha256_ctx *ctx);
void fl_sha256_update(fl_sha256_ctx *ctx, const uint8_t *data, size_t len);
void fl_sha256_final(fl_sha256_ctx *ctx, uint8_t digest[FL_SHA256_DIGEST_SIZE]);
/* One call: digest = SHA-256(data). */
void fl_sha256(const uint8_t *data, size_t len, uint8_t digest[FL_SHA256_DIGEST_SIZE]);

/* HMAC-SHA256 with the key already absorbed: set up once per key, then copy per message. */
typedef struct fl_hmac_key {
    fl_sha256_ctx inner;   /* state after (K0 xor ipad) */
    fl_sha256_ctx outer;   /* state after (K0 xor opad) */
} fl_hmac_key;

/* Derive K0 (RFC 2104 section 2: a key longer than the block is hashed first, a shorter one
 * is zero-padded) and the two padded states. */
void fl_hmac_key_init(fl_hmac_key *hk, const uint8_t *key, size_t key_len);
/* mac = HMAC(K, data) for the key set up in hk (hk is not changed). */
void fl_hmac_sha256(const fl_hmac_key *hk, const uint8_t *data, size_t len,
                    uint8_t mac[FL_SHA256_DIGEST_SIZE]);
/* The same over the concatenation of two byte strings (no copy into one buffer). */
void fl_hmac_sha256_2(const fl_hmac_key *hk, const uint8_t *a, size_t a_len,
                      const uint8_t *b, size_t b_len, uint8_t mac[FL_SHA256_DIGEST_SIZE]);
/* 1 if the n bytes are equal, else 0; the time does not depend on where they differ. */
int fl_equal_ct(const uint8_t *a, const uint8_t *b, size_t n);
/* Overwrite n bytes with zeros in a way the compiler may not drop (key material). */
void fl_wipe(void *p, size_t n);

#endif
