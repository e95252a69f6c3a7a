/* fl_unit_tests [NAME...]: run every unit test (or the named ones); one line per test, a
 * summary line "N checks, F failed", exit 0 only if no check failed. */
#include "fl_test.h"
#include "tests.h"

#define FL_ENTRY(name) {#name, name},
static const fl_test_case cases[] = {FL_TEST_LIST(FL_ENTRY)};
#undef FL_ENTRY

int main(int argc, char **argv)
{
    size_t i;
    int ran = 0, bad_tests = 0;
    for (i = 0; i < sizeof cases / sizeof cases[0]; ++i) {
        int before = fl_test_failures, selected = argc < 2, a;
        for (a = 1; a < argc; ++a) {
            if (strcmp(argv[a], cases[i].name) == 0) {
                selected = 1;
            }
        }
        if (!selected) {
            continue;
        }
        cases[i].fn();
        ++ran;
        bad_tests += fl_test_failures != before;
        printf("%s %s\n", fl_test_failures == before ? "PASS" : "FAIL", cases[i].name);
    }
    printf("%d tests, %d checks, %d failed checks, %d failed tests\n", ran, fl_test_checks,
           fl_test_failures, bad_tests);
    return (fl_test_failures == 0 && ran > 0) ? 0 : 1;
}
