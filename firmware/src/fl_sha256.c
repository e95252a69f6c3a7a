/* SHA-256 from FIPS 180-4 (August 2015), sections 4.1.2, 4.2.2, 5.1.1, 5.3.3 and 6.2;
 * HMAC from RFC 2104 section 2. */
#include "fl_sha256.h"

/* FIPS 180-4 section 4.2.2: the first 32 bits of the fractional parts of the cube roots of the
 * first 64 primes. */
static const uint32_t K[64] = {
    0x428a2f98u, 0x71374491u, 0xb5c0fbcfu, 0xe9b5dba5u, 0x3956c25bu, 0x59f111f1u, 0x923f82a4u,
    0xab1c5ed5u, 0xd807aa98u, 0x12835b01u, 0x243185beu, 0x550c7dc3u, 0x72be5d74u, 0x80deb1feu,
    0x9bdc06a7u, 0xc19bf174u, 0xe49b69c1u, 0xefbe4786u, 0x0fc19dc6u, 0x240ca1ccu, 0x2de92c6fu,
    0x4a7484aau, 0x5cb0a9dcu, 0x76f988dau, 0x983e5152u, 0xa831c66du, 0xb00327c8u, 0xbf597fc7u,
    0xc6e00bf3u, 0xd5a79147u, 0x06ca6351u, 0x14292967u, 0x27b70a85u, 0x2e1b2138u, 0x4d2c6dfcu,
    0x53380d13u, 0x650a7354u, 0x766a0abbu, 0x81c2c92eu, 0x92722c85u, 0xa2bfe8a1u, 0xa81a664bu,
    0xc24b8b70u, 0xc76c51a3u, 0xd192e819u, 0xd6990624u, 0xf40e3585u, 0x106aa070u, 0x19a4c116u,
    0x1e376c08u, 0x2748774cu, 0x34b0bcb5u, 0x391c0cb3u, 0x4ed8aa4au, 0x5b9cca4fu, 0x682e6ff3u,
    0x748f82eeu, 0x78a5636fu, 0x84c87814u, 0x8cc70208u, 0x90befffau, 0xa4506cebu, 0xbef9a3f7u,
    0xc67178f2u};

#define ROTR(x, n) (((x) >> (n)) | ((x) << (32u - (n))))
#define CH(x, y, z) (((x) & (y)) ^ (~(x) & (z)))
#define MAJ(x, y, z) (((x) & (y)) ^ ((x) & (z)) ^ ((y) & (z)))
#define BSIG0(x) (ROTR(x, 2u) ^ ROTR(x, 13u) ^ ROTR(x, 22u))
#define BSIG1(x) (ROTR(x, 6u) ^ ROTR(x, 11u) ^ ROTR(x, 25u))
#define SSIG0(x) (ROTR(x, 7u) ^ ROTR(x, 18u) ^ ((x) >> 3u))
#define SSIG1(x) (ROTR(x, 17u) ^ ROTR(x, 19u) ^ ((x) >> 10u))

/* Section 6.2.2: one 512-bit block into H. The schedule is kept in a 16-word ring (W[t] only
 * depends on the 16 before it), 64 bytes of stack instead of 256. */
static void compress(uint32_t h[8], const uint8_t block[64])
{
    uint32_t w[16];
    uint32_t a = h[0], b = h[1], c = h[2], d = h[3], e = h[4], f = h[5], g = h[6], hh = h[7];
    unsigned t;
    for (t = 0; t < 16u; ++t) {
        w[t] = ((uint32_t)block[4u * t] << 24) | ((uint32_t)block[4u * t + 1u] << 16)
             | ((uint32_t)block[4u * t + 2u] << 8) | (uint32_t)block[4u * t + 3u];
    }
    for (t = 0; t < 64u; ++t) {
        uint32_t t1, t2, wt;
        if (t < 16u) {
            wt = w[t];
        } else {
            wt = SSIG1(w[(t - 2u) & 15u]) + w[(t - 7u) & 15u] + SSIG0(w[(t - 15u) & 15u])
               + w[t & 15u];
            w[t & 15u] = wt;
        }
        t1 = hh + BSIG1(e) + CH(e, f, g) + K[t] + wt;
        t2 = BSIG0(a) + MAJ(a, b, c);
        hh = g;
        g = f;
        f = e;
        e = d + t1;
        d = c;
        c = b;
        b = a;
        a = t1 + t2;
    }
    h[0] += a; h[1] += b; h[2] += c; h[3] += d;
    h[4] += e; h[5] += f; h[6] += g; h[7] += hh;
    fl_wipe(w, sizeof w);
}

void fl_sha256_init(fl_sha256_ctx *ctx)
{
    /* Section 5.3.3: the first 32 bits of the fractional parts of the square roots of the
     * first 8 primes. */
    ctx->h[0] = 0x6a09e667u; ctx->h[1] = 0xbb67ae85u; ctx->h[2] = 0x3c6ef372u;
    ctx->h[3] = 0xa54ff53au; ctx->h[4] = 0x510e527fu; ctx->h[5] = 0x9b05688cu;
    ctx->h[6] = 0x1f83d9abu; ctx->h[7] = 0x5be0cd19u;
    ctx->length_bytes = 0;
    ctx->fill = 0;
}

void fl_sha256_update(fl_sha256_ctx *ctx, const uint8_t *data, size_t len)
{
    ctx->length_bytes += (uint64_t)len;
    while (len > 0) {
        size_t take = FL_SHA256_BLOCK_SIZE - ctx->fill;
        size_t i;
        if (take > len) {
            take = len;
        }
        for (i = 0; i < take; ++i) {
            ctx->block[ctx->fill + i] = data[i];
        }
        ctx->fill += (uint32_t)take;
        data += take;
        len -= take;
        if (ctx->fill == FL_SHA256_BLOCK_SIZE) {
            compress(ctx->h, ctx->block);
            ctx->fill = 0;
        }
    }
}

void fl_sha256_final(fl_sha256_ctx *ctx, uint8_t digest[FL_SHA256_DIGEST_SIZE])
{
    /* Section 5.1.1: a 1 bit, zeros to 448 mod 512, then the length in bits as 64 bits,
     * big-endian. */
    uint64_t bits = ctx->length_bytes * 8u;
    unsigned i;
    ctx->block[ctx->fill++] = 0x80u;
    if (ctx->fill > 56u) {
        while (ctx->fill < 64u) {
            ctx->block[ctx->fill++] = 0;
        }
        compress(ctx->h, ctx->block);
        ctx->fill = 0;
    }
    while (ctx->fill < 56u) {
        ctx->block[ctx->fill++] = 0;
    }
    for (i = 0; i < 8u; ++i) {
        ctx->block[56u + i] = (uint8_t)(bits >> (56u - 8u * i));
    }
    compress(ctx->h, ctx->block);
    for (i = 0; i < 8u; ++i) {
        digest[4u * i] = (uint8_t)(ctx->h[i] >> 24);
        digest[4u * i + 1u] = (uint8_t)(ctx->h[i] >> 16);
        digest[4u * i + 2u] = (uint8_t)(ctx->h[i] >> 8);
        digest[4u * i + 3u] = (uint8_t)ctx->h[i];
    }
    fl_wipe(ctx, sizeof *ctx);
}

void fl_sha256(const uint8_t *data, size_t len, uint8_t digest[FL_SHA256_DIGEST_SIZE])
{
    fl_sha256_ctx ctx;
    fl_sha256_init(&ctx);
    fl_sha256_update(&ctx, data, len);
    fl_sha256_final(&ctx, digest);
}

void fl_hmac_key_init(fl_hmac_key *hk, const uint8_t *key, size_t key_len)
{
    uint8_t k0[FL_SHA256_BLOCK_SIZE];
    uint8_t pad[FL_SHA256_BLOCK_SIZE];
    unsigned i;
    for (i = 0; i < FL_SHA256_BLOCK_SIZE; ++i) {
        k0[i] = 0;
    }
    if (key_len > FL_SHA256_BLOCK_SIZE) {
        fl_sha256(key, key_len, k0);
    } else {
        for (i = 0; i < key_len; ++i) {
            k0[i] = key[i];
        }
    }
    for (i = 0; i < FL_SHA256_BLOCK_SIZE; ++i) {
        pad[i] = (uint8_t)(k0[i] ^ 0x36u);
    }
    fl_sha256_init(&hk->inner);
    fl_sha256_update(&hk->inner, pad, sizeof pad);
    for (i = 0; i < FL_SHA256_BLOCK_SIZE; ++i) {
        pad[i] = (uint8_t)(k0[i] ^ 0x5cu);
    }
    fl_sha256_init(&hk->outer);
    fl_sha256_update(&hk->outer, pad, sizeof pad);
    fl_wipe(k0, sizeof k0);
    fl_wipe(pad, sizeof pad);
}

void fl_hmac_sha256_2(const fl_hmac_key *hk, const uint8_t *a, size_t a_len,
                      const uint8_t *b, size_t b_len, uint8_t mac[FL_SHA256_DIGEST_SIZE])
{
    fl_sha256_ctx ctx = hk->inner;
    uint8_t inner[FL_SHA256_DIGEST_SIZE];
    fl_sha256_update(&ctx, a, a_len);
    if (b_len > 0) {
        fl_sha256_update(&ctx, b, b_len);
    }
    fl_sha256_final(&ctx, inner);
    ctx = hk->outer;
    fl_sha256_update(&ctx, inner, sizeof inner);
    fl_sha256_final(&ctx, mac);
    fl_wipe(inner, sizeof inner);
}

void fl_hmac_sha256(const fl_hmac_key *hk, const uint8_t *data, size_t len,
                    uint8_t mac[FL_SHA256_DIGEST_SIZE])
{
    fl_hmac_sha256_2(hk, data, len, data, 0, mac);
}

int fl_equal_ct(const uint8_t *a, const uint8_t *b, size_t n)
{
    uint8_t diff = 0;
    size_t i;
    for (i = 0; i < n; ++i) {
        diff = (uint8_t)(diff | (a[i] ^ b[i]));
    }
    return diff == 0;
}

void fl_wipe(void *p, size_t n)
{
    volatile uint8_t *v = (volatile uint8_t *)p;
    while (n-- > 0) {
        *v++ = 0;
    }
}
