/* Protocol v3's test vectors (docs/hardware.md, "Test vectors" and "Window decisions"), copied
 * from the contract's text: the hello, challenge, session key, commands and sample, byte for
 * byte, and every window decision. */
#include "fl_test.h"
#include "fl_protocol.h"
#include "tests.h"

static const char *KEY_HEX = "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f";
static const char *BOOT_HEX = "a0a1a2a3a4a5a6a7a8a9aaabacadaeaf";
static const char *HOST_HEX = "b0b1b2b3b4b5b6b7b8b9babbbcbdbebf";

static void setup(fl_hmac_key *k, uint8_t boot[16], uint8_t host[16])
{
    uint8_t key[32];
    CHECK(fl_test_unhex(KEY_HEX, key, sizeof key) == 32);
    CHECK(fl_test_unhex(BOOT_HEX, boot, 16) == 16);
    CHECK(fl_test_unhex(HOST_HEX, host, 16) == 16);
    fl_hmac_key_init(k, key, sizeof key);
}

void test_vector_hello_challenge(void)
{
    fl_hmac_key k;
    uint8_t boot[16], host[16], hello[FL_HELLO_SIZE], chal[FL_CHALLENGE_SIZE], got[16];
    fl_challenge c;
    setup(&k, boot, host);
    fl_encode_hello(&k, host, hello);
    CHECK(fl_test_bytes_are(hello, 24, "46580303b0b1b2b3b4b5b6b7b8b9babbbcbdbebf00000000"));
    CHECK(fl_test_bytes_are(hello + 24, 16, "7e8ee0cee65e8ec8978eae0d1ce2091c"));
    CHECK(fl_decode_hello(&k, hello, sizeof hello, got) == FL_OK);
    CHECK(memcmp(got, host, 16) == 0);
    hello[30] ^= 0x10u;
    CHECK(fl_decode_hello(&k, hello, sizeof hello, got) == FL_UNAUTHENTICATED);
    CHECK(fl_decode_hello(&k, hello, sizeof hello - 1, got) == FL_MALFORMED);
    memcpy(c.boot_nonce, boot, 16);
    memcpy(c.host_nonce, host, 16);
    c.session = 1;
    c.torque_limit = 10.0f;
    c.timeout_us = 100000u;
    fl_encode_challenge(&k, &c, chal);
    CHECK(fl_test_bytes_are(chal, 48,
        "46580304a0a1a2a3a4a5a6a7a8a9aaabacadaeaf01000000b0b1b2b3b4b5b6b7b8b9babbbcbdbebf"
        "00002041a0860100"));
    CHECK(fl_test_bytes_are(chal + 48, 16, "2e54820239622bb6b298c28aa777a185"));
}

void test_vector_session_keys(void)
{
    fl_hmac_key k, sk;
    uint8_t boot[16], host[16], boot2[16], skb[32];
    setup(&k, boot, host);
    fl_session_key(&k, boot, 1u, host, &sk, skb);
    CHECK(fl_test_bytes_are(skb, 32,
        "86156d4ec46c48cf780c92dc5d5d9c169b4ea41bd7b50bb0258318f0267a4e4f"));
    CHECK(fl_test_unhex("c0c1c2c3c4c5c6c7c8c9cacbcccdcecf", boot2, 16) == 16);
    fl_session_key(&k, boot2, 1u, host, &sk, skb);
    CHECK(fl_test_bytes_are(skb, 32,
        "0e94a5dcd20837c9429ce307398c8898b776ef658ab3859b623a4225ed399207"));
}

void test_vector_commands_sample(void)
{
    fl_hmac_key k, sk, sk2;
    uint8_t boot[16], host[16], boot2[16], pkt[FL_SAMPLE_SIZE], mac2[16];
    fl_command c, back;
    fl_sample s;
    setup(&k, boot, host);
    fl_session_key(&k, boot, 1u, host, &sk, NULL);
    c.session = 1;
    c.seq = 1;
    c.host_time_us = 1000000u;
    c.torque = 0.0f;
    c.flags = 0;
    fl_encode_command(&sk, &c, pkt);
    CHECK(fl_test_bytes_are(pkt, 28, "46580302010000000100000040420f00000000000000000000000000"));
    CHECK(fl_test_bytes_are(pkt + 28, 16, "bf221d45f4f4cef9e5d939234a3c318f"));
    /* boot 2: the recorded command1 fails under its key; its MAC there would be another. */
    CHECK(fl_test_unhex("c0c1c2c3c4c5c6c7c8c9cacbcccdcecf", boot2, 16) == 16);
    fl_session_key(&k, boot2, 1u, host, &sk2, NULL);
    CHECK(fl_decode_command(&sk2, pkt, FL_COMMAND_SIZE, &back) == FL_UNAUTHENTICATED);
    fl_mac16(&sk2, pkt, 28, mac2);
    CHECK(fl_test_bytes_are(mac2, 16, "fd458e0a00073fcf0bf6842396dc9e33"));
    c.seq = 2;
    c.host_time_us = 1001000u;
    c.torque = 12.5f;
    c.flags = FL_COMMAND_ENABLE;
    fl_encode_command(&sk, &c, pkt);
    CHECK(fl_test_bytes_are(pkt, 28, "46580302010000000200000028460f00000000000000484101000000"));
    CHECK(fl_test_bytes_are(pkt + 28, 16, "bad3609f41c835cd2ecd655d4e70dbc2"));
    CHECK(fl_decode_command(&sk, pkt, FL_COMMAND_SIZE, &back) == FL_OK);
    CHECK(back.session == 1u && back.seq == 2u && back.host_time_us == 1001000u
          && back.torque == 12.5f && back.flags == 1u);
    s.session = 1;
    s.seq = 1;
    s.device_time_us = 5000000u;
    s.encoder_count = 16000u;
    s.strain_volts = 0.125f;
    s.status = 0x21u;
    s.last_command_seq = 2;
    s.applied_torque = 10.0f;
    fl_encode_sample(&sk, &s, pkt);
    CHECK(fl_test_bytes_are(pkt, 40,
        "465803010100000001000000404b4c0000000000803e00000000003e210000000200000000002041"));
    CHECK(fl_test_bytes_are(pkt + 40, 16, "06491274d4a08f9f86f9d2b25fa9e10c"));
}

void test_vector_bit_flips(void)
{
    /* "Changing any bit of a body must change the MAC": every bit of command2's body. */
    fl_hmac_key k, sk;
    uint8_t boot[16], host[16], pkt[FL_COMMAND_SIZE];
    fl_command c, back;
    unsigned bit, bad = 0;
    setup(&k, boot, host);
    fl_session_key(&k, boot, 1u, host, &sk, NULL);
    c.session = 1; c.seq = 2; c.host_time_us = 1001000u; c.torque = 12.5f; c.flags = 1;
    for (bit = 0; bit < 28u * 8u; ++bit) {
        fl_encode_command(&sk, &c, pkt);
        pkt[bit / 8u] ^= (uint8_t)(1u << (bit % 8u));
        /* a flip in the header is malformed, anywhere else unauthenticated: never OK */
        bad += fl_decode_command(&sk, pkt, sizeof pkt, &back) == FL_OK;
    }
    CHECK(bad == 0);
}

void test_window_vectors(void)
{
    /* docs/hardware.md "window-vectors", one line each. */
    CHECK(fl_seq_forward(5u, 6u));
    CHECK(!fl_seq_forward(5u, 5u));
    CHECK(!fl_seq_forward(5u, 4u));
    CHECK(fl_seq_forward(5u, 300u));
    CHECK(fl_seq_forward(4294967295u, 0u));
    CHECK(fl_seq_forward(0u, 2147483647u));
    CHECK(!fl_seq_forward(0u, 2147483648u));
    CHECK(!fl_seq_forward(10u, 2147483658u));
    CHECK(!fl_seq_forward(2147483648u, 0u));
    CHECK(fl_seq_forward(0u, 1u));
    CHECK(fl_time_forward(5000000u, 5001000u));
    CHECK(!fl_time_forward(5000000u, 5000000u));
    CHECK(!fl_time_forward(5000000u, 4999000u));
}

void test_wire_fields(void)
{
    /* Little-endian on any CPU; f32 as IEEE-754 binary32 (10.0 = 0x41200000). */
    uint8_t b[8];
    fl_put_u64(b, 0x0102030405060708ull);
    CHECK(b[0] == 8 && b[7] == 1 && fl_get_u64(b) == 0x0102030405060708ull);
    fl_put_f32(b, 10.0f);
    CHECK(fl_get_u32(b) == 0x41200000u && fl_get_f32(b) == 10.0f);
    CHECK(fl_is_finite(1.0f) && !fl_is_finite(1.0f / (b[7] * 0.0f)));
}
