#include "fl_test.h"

int fl_test_failures = 0;
int fl_test_checks = 0;

static int nibble(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

int fl_test_unhex(const char *hex, uint8_t *out, size_t cap)
{
    size_t n = 0;
    while (hex[0] != '\0') {
        int hi, lo;
        if (hex[0] == ' ') {
            ++hex;
            continue;
        }
        hi = nibble(hex[0]);
        lo = hex[1] == '\0' ? -1 : nibble(hex[1]);
        if (hi < 0 || lo < 0 || n >= cap) {
            return -1;
        }
        out[n++] = (uint8_t)(hi * 16 + lo);
        hex += 2;
    }
    return (int)n;
}

int fl_test_bytes_are(const uint8_t *got, size_t n, const char *hex)
{
    uint8_t want[512];
    int w = fl_test_unhex(hex, want, sizeof want);
    size_t i;
    if (w == (int)n && memcmp(got, want, n) == 0) {
        return 1;
    }
    printf("    got  ");
    for (i = 0; i < n; ++i) printf("%02x", got[i]);
    printf("\n    want %s\n", hex);
    return 0;
}
