/* A minimal unit-test runner: CHECK records a failure and goes on; the binary exits 1 if any
 * check failed, and prints one line per test. */
#ifndef FL_TEST_H
#define FL_TEST_H

#include <stdio.h>
#include <string.h>
#include <stdint.h>
#include <stddef.h>

extern int fl_test_failures;
extern int fl_test_checks;

#define CHECK(cond) \
    do { \
        ++fl_test_checks; \
        if (!(cond)) { \
            ++fl_test_failures; \
            printf("    FAIL %s:%d: %s\n", __FILE__, __LINE__, #cond); \
        } \
    } while (0)

#define CHECK_MSG(cond, ...) \
    do { \
        ++fl_test_checks; \
        if (!(cond)) { \
            ++fl_test_failures; \
            printf("    FAIL %s:%d: %s: ", __FILE__, __LINE__, #cond); \
            printf(__VA_ARGS__); \
            printf("\n"); \
        } \
    } while (0)

/* Hex text ("ab01...") to bytes; returns the byte count, or -1 on bad text. */
int fl_test_unhex(const char *hex, uint8_t *out, size_t cap);
/* 1 if the n bytes equal the hex text (printing both on a mismatch). */
int fl_test_bytes_are(const uint8_t *got, size_t n, const char *hex);

typedef void (*fl_test_fn)(void);
typedef struct fl_test_case {
    const char *name;
    fl_test_fn fn;
} fl_test_case;

#endif
