/* check.h - the C tests' one assertion macro: counts passes and failures, prints each
 * failure with its location and a printf-style message; main prints the totals. */
#ifndef TFMS3_TEST_CHECK_H
#define TFMS3_TEST_CHECK_H
#include <stdio.h>

static int passed = 0, failed = 0;
#define CHECK(cond, ...)                                                   \
    do {                                                                   \
        if (cond) {                                                        \
            passed++;                                                      \
        } else {                                                           \
            failed++;                                                      \
            printf("FAIL %s:%d: %s: ", __FILE__, __LINE__, #cond);         \
            printf(__VA_ARGS__);                                           \
            printf("\n");                                                  \
        }                                                                  \
    } while (0)
#endif
