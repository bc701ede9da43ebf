/* Minimal assertion helpers for the C tests: each failed check prints file:line and the values, and
 * the test's exit status is the number of failures (capped). Exit 77 means "skipped" to meson. */
#ifndef SLFM_TESTS_CHECK_H
#define SLFM_TESTS_CHECK_H

#include <math.h>
#include <stdio.h>
#include <stdlib.h>

static int check_failures;

#define CHECK(cond)                                                                                     \
    do {                                                                                                \
        if (!(cond)) {                                                                                  \
            fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond);                    \
            check_failures++;                                                                           \
        }                                                                                               \
    } while (0)

#define CHECK_MSG(cond, ...)                                                                            \
    do {                                                                                                \
        if (!(cond)) {                                                                                  \
            fprintf(stderr, "%s:%d: CHECK failed: %s: ", __FILE__, __LINE__, #cond);                    \
            fprintf(stderr, __VA_ARGS__);                                                               \
            fputc('\n', stderr);                                                                        \
            check_failures++;                                                                           \
        }                                                                                               \
    } while (0)

#define CHECK_INT(a, b)                                                                                 \
    do {                                                                                                \
        long long a_ = (long long)(a), b_ = (long long)(b);                                             \
        if (a_ != b_) {                                                                                 \
            fprintf(stderr, "%s:%d: CHECK_INT failed: %s = %lld, %s = %lld\n", __FILE__, __LINE__, #a,  \
                    a_, #b, b_);                                                                        \
            check_failures++;                                                                           \
        }                                                                                               \
    } while (0)

/* |a - b| <= tol * max(1, |b|) */
#define CHECK_CLOSE(a, b, tol)                                                                          \
    do {                                                                                                \
        double a_ = (double)(a), b_ = (double)(b), t_ = (double)(tol);                                  \
        double s_ = fabs(b_) > 1 ? fabs(b_) : 1;                                                        \
        if (!(fabs(a_ - b_) <= t_ * s_)) {                                                              \
            fprintf(stderr, "%s:%d: CHECK_CLOSE failed: %s = %.9g, %s = %.9g (tol %g)\n", __FILE__,     \
                    __LINE__, #a, a_, #b, b_, t_);                                                      \
            check_failures++;                                                                           \
        }                                                                                               \
    } while (0)

static inline int check_exit(void)
{
    if (check_failures)
        fprintf(stderr, "%d check(s) failed\n", check_failures);
    return check_failures > 100 ? 100 : check_failures;
}

#define SKIP_TEST(...)                                                                                  \
    do {                                                                                                \
        fprintf(stderr, "SKIP: " __VA_ARGS__);                                                          \
        fputc('\n', stderr);                                                                            \
        exit(77);                                                                                       \
    } while (0)

#endif
