/* SHA-256 against FIPS 180-4's examples and HMAC-SHA256 against RFC 4231's test cases 1-7. */
#include "fl_test.h"
#include "fl_sha256.h"
#include "tests.h"

static void sha_of(const char *text, uint8_t d[32])
{
    fl_sha256((const uint8_t *)text, strlen(text), d);
}

void test_sha256_fips_examples(void)
{
    uint8_t d[32];
    fl_sha256_ctx ctx;
    uint8_t a[1000];
    unsigned i;
    /* FIPS 180-4 examples (NIST CSRC "SHA256.pdf"): the one-block and two-block messages. */
    sha_of("abc", d);
    CHECK(fl_test_bytes_are(d, 32,
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"));
    sha_of("abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq", d);
    CHECK(fl_test_bytes_are(d, 32,
        "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1"));
    /* One million 'a', fed in 1000 pieces of 1000 bytes. */
    memset(a, 'a', sizeof a);
    fl_sha256_init(&ctx);
    for (i = 0; i < 1000u; ++i) {
        fl_sha256_update(&ctx, a, sizeof a);
    }
    fl_sha256_final(&ctx, d);
    CHECK(fl_test_bytes_are(d, 32,
        "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0"));
}

void test_sha256_split_updates(void)
{
    /* The two-block message fed byte by byte and in odd pieces gives the one-call digest:
     * the block buffering, not only whole blocks. Messages of 55, 56 and 64 bytes cross the
     * padding's edge cases (the length fits / does not fit in the last block). */
    const char *msg = "abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq";
    uint8_t whole[32], parts[32], buf[64];
    size_t lens[] = {0, 1, 55, 56, 63, 64, 65};
    size_t k, i;
    fl_sha256_ctx ctx;
    fl_sha256_init(&ctx);
    for (i = 0; msg[i] != '\0'; ++i) {
        fl_sha256_update(&ctx, (const uint8_t *)msg + i, 1);
    }
    fl_sha256_final(&ctx, parts);
    sha_of(msg, whole);
    CHECK(memcmp(whole, parts, 32) == 0);
    memset(buf, 0x61, sizeof buf);
    for (k = 0; k < sizeof lens / sizeof lens[0]; ++k) {
        size_t n = lens[k];
        fl_sha256(buf, n > 64 ? 64 : n, whole);
        fl_sha256_init(&ctx);
        fl_sha256_update(&ctx, buf, n / 3);
        fl_sha256_update(&ctx, buf, (n > 64 ? 64 : n) - n / 3);
        fl_sha256_final(&ctx, parts);
        CHECK_MSG(memcmp(whole, parts, 32) == 0, "length %u", (unsigned)n);
    }
    /* The empty message (FIPS 180-4 has no example for it; the digest is the one every
     * SHA-256 implementation gives, e.g. Python's hashlib). */
    fl_sha256(buf, 0, whole);
    CHECK(fl_test_bytes_are(whole, 32,
        "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"));
}

static void hmac_case(const char *name, const uint8_t *key, size_t key_len, const uint8_t *data,
                      size_t len, const char *want_hex, size_t want_len)
{
    fl_hmac_key hk;
    uint8_t mac[32];
    fl_hmac_key_init(&hk, key, key_len);
    fl_hmac_sha256(&hk, data, len, mac);
    CHECK_MSG(fl_test_bytes_are(mac, want_len, want_hex), "RFC 4231 %s", name);
}

void test_hmac_rfc4231(void)
{
    uint8_t key[131], data[50];
    size_t i;
    /* Test case 1 */
    memset(key, 0x0b, 20);
    hmac_case("test case 1", key, 20, (const uint8_t *)"Hi There", 8,
              "b0344c61d8db38535ca8afceaf0bf12b881dc200c9833da726e9376c2e32cff7", 32);
    /* Test case 2: a key shorter than the output */
    hmac_case("test case 2", (const uint8_t *)"Jefe", 4,
              (const uint8_t *)"what do ya want for nothing?", 28,
              "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843", 32);
    /* Test case 3 */
    memset(key, 0xaa, 20);
    memset(data, 0xdd, 50);
    hmac_case("test case 3", key, 20, data, 50,
              "773ea91e36800e46854db8ebd09181a72959098b3ef8c122d9635514ced565fe", 32);
    /* Test case 4 */
    for (i = 0; i < 25; ++i) key[i] = (uint8_t)(i + 1);
    memset(data, 0xcd, 50);
    hmac_case("test case 4", key, 25, data, 50,
              "82558a389a443c0ea4cc819899f2083a85f0faa3e578f8077a2e3ff46729665b", 32);
    /* Test case 5: the output truncated to 128 bits (the RFC gives only those) */
    memset(key, 0x0c, 20);
    hmac_case("test case 5", key, 20, (const uint8_t *)"Test With Truncation", 20,
              "a3b6167473100ee06e0c796c2955552b", 16);
    /* Test cases 6 and 7: a key longer than the block (hashed first) */
    memset(key, 0xaa, 131);
    hmac_case("test case 6", key, 131,
              (const uint8_t *)"Test Using Larger Than Block-Size Key - Hash Key First", 54,
              "60e431591ee0b67f0d8a26aacbf5b77f8e0bc6213728c5140546040f0ee37f54", 32);
    {
        const char *t7 = "This is a test using a larger than block-size key and a larger than "
                         "block-size data. The key needs to be hashed before being used by the "
                         "HMAC algorithm.";
        hmac_case("test case 7", key, 131, (const uint8_t *)t7, strlen(t7),
                  "9b09ffa71b942fcb27635fbcd5b0e944bfdc63644f0713938a7f51535c3a35e2", 32);
    }
}

void test_hmac_two_part_and_compare(void)
{
    /* The two-part MAC equals the MAC of the concatenation; fl_equal_ct finds a one-bit
     * difference anywhere. */
    fl_hmac_key hk;
    uint8_t whole[32], split[32], msg[100];
    size_t i, cut;
    for (i = 0; i < sizeof msg; ++i) msg[i] = (uint8_t)(i * 7 + 1);
    fl_hmac_key_init(&hk, msg, 32);
    fl_hmac_sha256(&hk, msg, sizeof msg, whole);
    for (cut = 0; cut <= sizeof msg; cut += 11) {
        fl_hmac_sha256_2(&hk, msg, cut, msg + cut, sizeof msg - cut, split);
        CHECK_MSG(memcmp(whole, split, 32) == 0, "cut at %u", (unsigned)cut);
    }
    CHECK(fl_equal_ct(whole, split, 32));
    for (i = 0; i < 32 * 8; i += 37) {
        memcpy(split, whole, 32);
        split[i / 8] ^= (uint8_t)(1u << (i % 8));
        CHECK(!fl_equal_ct(whole, split, 32));
    }
}
