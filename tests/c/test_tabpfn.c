/* C test of the TabPFN v2 regressor on its own (tfms3_tabpfn_*) through include/tfms3.h
 * and libtfms3.a: the golden predictions of the official tabpfn 2.2.1 on the tiny
 * random-weight checkpoint (crates/tabpfn/tests/golden/regressor), the embedded shipped
 * PFN, and the status of every bad input. Run from the repository root. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "tfms3.h"

#include "check.h"
#define CHECK_STATUS(expr, want)                                                                  \
    do {                                                                                          \
        tfms3_status s_ = (expr);                                                                 \
        CHECK(s_ == (want), "got %s (%s), want %s", tfms3_status_name(s_),                        \
              s_ ? tfms3_last_error_message() : "", tfms3_status_name(want));                    \
    } while (0)

#define GOLDEN_DIR "crates/tabpfn/tests/golden/regressor/"

/* One array of a golden file ("KEY ROWS COLS" line, then the values on one line). */
typedef struct {
    size_t rows, cols;
    double *v;
} rec;

static rec golden(const char *file, const char *key) {
    rec r = {0, 0, NULL};
    FILE *f = fopen(file, "r");
    if (!f) {
        printf("cannot open %s (run from the repository root)\n", file);
        exit(2);
    }
    /* the value lines are long (256 x 15 doubles): read header tokens, skip values */
    char name[128];
    size_t rows, cols;
    while (fscanf(f, "%127s %zu %zu", name, &rows, &cols) == 3) {
        int match = strcmp(name, key) == 0;
        if (match) r = (rec){rows, cols, malloc(rows * cols * sizeof(double))};
        for (size_t i = 0; i < rows * cols; i++) {
            double v;
            if (fscanf(f, "%lf", &v) != 1) {
                printf("%s: %s: short value line\n", file, name);
                exit(2);
            }
            if (match) r.v[i] = v;
        }
        if (match) break;
    }
    fclose(f);
    if (!r.v) {
        printf("%s: no key %s\n", file, key);
        exit(2);
    }
    return r;
}

/* max |a-b| / max|b|, the Rust golden tests' rel_err. */
static double rel_err(const double *a, const double *b, size_t n) {
    double scale = 1e-12, e = 0;
    for (size_t i = 0; i < n; i++) scale = fmax(scale, fabs(b[i]));
    for (size_t i = 0; i < n; i++) e = fmax(e, fabs(a[i] - b[i]) / scale);
    return e;
}

/* The official outputs with the fingerprint feature off: our pipeline agrees to float
 * noise (the Rust tests' 1e-3 bound; observed ~3e-6), for both golden problems. */
static void test_golden_tiny_model(void) {
    const char *ck = GOLDEN_DIR "tiny_reg.ckpt";
    struct {
        const char *file;
        size_t n_estimators;
        uint64_t seed;
    } cases[] = {{GOLDEN_DIR "e2e_search.txt", 8, 0}, {GOLDEN_DIR "e2e_nan.txt", 5, 42}};
    for (int c = 0; c < 2; c++) {
        rec xtr = golden(cases[c].file, "x_train"), ytr = golden(cases[c].file, "y_train");
        rec xte = golden(cases[c].file, "x_test"), want = golden(cases[c].file, "nofp_mean");
        rec wq = golden(cases[c].file, "nofp_quantiles"), wmed = golden(cases[c].file, "nofp_median");
        tfms3_tabpfn *t = NULL;
        CHECK_STATUS(tfms3_tabpfn_new(ck, cases[c].n_estimators, cases[c].seed, &t), TFMS3_OK);
        if (!t) continue;
        CHECK_STATUS(tfms3_tabpfn_set(t, "fingerprint", "false"), TFMS3_OK);
        CHECK_STATUS(tfms3_tabpfn_fit(t, xtr.v, xtr.rows, xtr.cols, ytr.v), TFMS3_OK);
        size_t m = xte.rows;
        double *mean = calloc(m, sizeof(double)), *mean2 = calloc(m, sizeof(double));
        double *med = calloc(m, sizeof(double)), *q = calloc(m * TFMS3_TABPFN_N_QUANTILES, sizeof(double));
        CHECK_STATUS(tfms3_tabpfn_predict(t, xte.v, m, xte.cols, mean), TFMS3_OK);
        double e = rel_err(mean, want.v, m);
        CHECK(e < 1e-3, "%s: mean rel err %g against the official tabpfn", cases[c].file, e);
        CHECK_STATUS(tfms3_tabpfn_predict_full(t, xte.v, m, xte.cols, mean2, med, q), TFMS3_OK);
        CHECK(memcmp(mean, mean2, m * sizeof(double)) == 0, "predict_full's mean is predict's, bit for bit");
        e = rel_err(med, wmed.v, m);
        CHECK(e < 1e-3, "%s: median rel err %g", cases[c].file, e);
        e = rel_err(q, wq.v, m * TFMS3_TABPFN_N_QUANTILES);
        CHECK(e < 1e-3, "%s: quantiles rel err %g", cases[c].file, e);
        printf("%s: mean rel err %.2e against the official tabpfn 2.2.1 (fingerprint off)\n", cases[c].file,
               rel_err(mean, want.v, m));
        free(mean), free(mean2), free(med), free(q);
        free(xtr.v), free(ytr.v), free(xte.v), free(want.v), free(wq.v), free(wmed.v);
        tfms3_tabpfn_free(t);
    }
}

enum { N = 24, M = 5, D = 3 };

static void make_data(double *x, double *y, double *xt) {
    for (int i = 0; i < N; i++) {
        for (int j = 0; j < D; j++) x[i * D + j] = sin(0.37 * (i * D + j) + 0.1 * j);
        y[i] = 100.0 + 5.0 * x[i * D] - 2.0 * x[i * D + 1] * x[i * D + 2];
    }
    for (int i = 0; i < M; i++)
        for (int j = 0; j < D; j++) xt[i * D + j] = cos(0.53 * (i * D + j));
}

/* The shipped PFN (model_path NULL): predictions are finite and in the target's range, the
 * same settings give the same bits, threads do not change them, NaN is a missing value. */
static void test_shipped_model(void) {
    double x[N * D], y[N], xt[M * D], a[M], b[M];
    make_data(x, y, xt);
    tfms3_tabpfn *t = NULL, *u = NULL;
    CHECK_STATUS(tfms3_tabpfn_new(NULL, 1, 0, &t), TFMS3_OK);
    CHECK_STATUS(tfms3_tabpfn_new(NULL, 1, 0, &u), TFMS3_OK);
    if (!t || !u) return;
    CHECK_STATUS(tfms3_tabpfn_set(t, "members", "safepower"), TFMS3_OK);
    CHECK_STATUS(tfms3_tabpfn_set(u, "members", "safepower"), TFMS3_OK);
    CHECK_STATUS(tfms3_tabpfn_set(u, "n_threads", "2"), TFMS3_OK);
    size_t d = 99;
    CHECK_STATUS(tfms3_tabpfn_n_features(t, &d), TFMS3_OK);
    CHECK(d == 0, "n_features before fit: %zu", d);
    CHECK_STATUS(tfms3_tabpfn_fit(t, x, N, D, y), TFMS3_OK);
    CHECK_STATUS(tfms3_tabpfn_fit(u, x, N, D, y), TFMS3_OK);
    CHECK_STATUS(tfms3_tabpfn_n_features(t, &d), TFMS3_OK);
    CHECK(d == D, "n_features after fit: %zu", d);
    CHECK_STATUS(tfms3_tabpfn_predict(t, xt, M, D, a), TFMS3_OK);
    CHECK_STATUS(tfms3_tabpfn_predict(u, xt, M, D, b), TFMS3_OK);
    CHECK(memcmp(a, b, sizeof a) == 0, "the same settings (and any thread count) give the same bits");
    for (int i = 0; i < M; i++) CHECK(isfinite(a[i]) && a[i] > 90 && a[i] < 110, "mean[%d] = %g", i, a[i]);
    /* the official ensemble of 8 members, and a missing value */
    CHECK_STATUS(tfms3_tabpfn_set(u, "members", "official"), TFMS3_OK);
    CHECK_STATUS(tfms3_tabpfn_set(u, "n_estimators", "8"), TFMS3_OK);
    x[4] = NAN;
    xt[2] = NAN;
    CHECK_STATUS(tfms3_tabpfn_fit(u, x, N, D, y), TFMS3_OK);
    CHECK_STATUS(tfms3_tabpfn_predict(u, xt, M, D, b), TFMS3_OK);
    for (int i = 0; i < M; i++) CHECK(isfinite(b[i]) && b[i] > 90 && b[i] < 110, "official mean[%d] = %g", i, b[i]);
    /* m = 0 writes nothing */
    double sentinel = 7.0;
    CHECK_STATUS(tfms3_tabpfn_predict(u, xt, 0, D, &sentinel), TFMS3_OK);
    CHECK(sentinel == 7.0, "m = 0 wrote %g", sentinel);
    tfms3_tabpfn_free(t);
    tfms3_tabpfn_free(u);
}

static void test_bad_inputs(void) {
    double x[N * D], y[N], xt[M * D], out[M];
    make_data(x, y, xt);
    tfms3_tabpfn *t = (tfms3_tabpfn *)&out; /* overwritten with NULL on failure */
    CHECK_STATUS(tfms3_tabpfn_new(NULL, 1, 0, NULL), TFMS3_NULL_POINTER);
    CHECK(strstr(tfms3_last_error_message(), "out") != NULL, "%s", tfms3_last_error_message());
    CHECK_STATUS(tfms3_tabpfn_new(NULL, 0, 0, &t), TFMS3_INVALID_ARGUMENT);
    CHECK(t == NULL, "out is NULL after a failure");
    CHECK_STATUS(tfms3_tabpfn_new(NULL, TFMS3_TABPFN_MAX_ESTIMATORS + 1, 0, &t), TFMS3_INVALID_ARGUMENT);
    CHECK_STATUS(tfms3_tabpfn_new("/nonexistent/model.ckpt", 1, 0, &t), TFMS3_NOT_FOUND);
    CHECK_STATUS(tfms3_tabpfn_new("/tmp", 1, 0, &t), TFMS3_INVALID_ARGUMENT);
    char bad[] = "/tmp/tfms3_test_tabpfn_XXXXXX";
    int fd = mkstemp(bad);
    if (fd >= 0) {
        const char junk[] = "PK\003\004 not a checkpoint at all";
        CHECK(write(fd, junk, sizeof junk) == (ssize_t)sizeof junk, "write");
        close(fd);
        CHECK_STATUS(tfms3_tabpfn_new(bad, 1, 0, &t), TFMS3_CORRUPT_FILE);
        unlink(bad);
    }
    CHECK_STATUS(tfms3_tabpfn_new(NULL, 1, 0, &t), TFMS3_OK);
    if (!t) return;
    /* settings */
    CHECK_STATUS(tfms3_tabpfn_set(t, "bogus", "1"), TFMS3_INVALID_ARGUMENT);
    CHECK_STATUS(tfms3_tabpfn_set(t, "members", "quantile"), TFMS3_INVALID_ARGUMENT);
    CHECK_STATUS(tfms3_tabpfn_set(t, "n_estimators", "0"), TFMS3_INVALID_ARGUMENT);
    CHECK_STATUS(tfms3_tabpfn_set(t, "n_threads", "0"), TFMS3_INVALID_ARGUMENT);
    CHECK_STATUS(tfms3_tabpfn_set(t, "fingerprint", "maybe"), TFMS3_INVALID_ARGUMENT);
    CHECK_STATUS(tfms3_tabpfn_set(t, NULL, "1"), TFMS3_NULL_POINTER);
    CHECK_STATUS(tfms3_tabpfn_set(NULL, "n_threads", "1"), TFMS3_NULL_POINTER);
    /* predict before fit */
    CHECK_STATUS(tfms3_tabpfn_predict(t, xt, M, D, out), TFMS3_INVALID_STATE);
    /* fit */
    CHECK_STATUS(tfms3_tabpfn_fit(NULL, x, N, D, y), TFMS3_NULL_POINTER);
    CHECK_STATUS(tfms3_tabpfn_fit(t, NULL, N, D, y), TFMS3_NULL_POINTER);
    CHECK(strstr(tfms3_last_error_message(), "x is NULL") != NULL, "%s", tfms3_last_error_message());
    CHECK_STATUS(tfms3_tabpfn_fit(t, x, N, D, NULL), TFMS3_NULL_POINTER);
    CHECK_STATUS(tfms3_tabpfn_fit(t, x, 0, D, y), TFMS3_DIMENSION_MISMATCH);
    CHECK_STATUS(tfms3_tabpfn_fit(t, x, N, 0, y), TFMS3_DIMENSION_MISMATCH);
    CHECK_STATUS(tfms3_tabpfn_fit(t, x, SIZE_MAX / 2, 3, y), TFMS3_INVALID_ARGUMENT);
    y[3] = INFINITY;
    CHECK_STATUS(tfms3_tabpfn_fit(t, x, N, D, y), TFMS3_NON_FINITE);
    y[3] = NAN;
    CHECK_STATUS(tfms3_tabpfn_fit(t, x, N, D, y), TFMS3_NON_FINITE);
    y[3] = 1e300; /* finite as a double, infinite as the f32 the model computes in */
    CHECK_STATUS(tfms3_tabpfn_fit(t, x, N, D, y), TFMS3_NON_FINITE);
    y[3] = 1.0;
    x[5] = INFINITY;
    CHECK_STATUS(tfms3_tabpfn_fit(t, x, N, D, y), TFMS3_NON_FINITE);
    x[5] = -1e39;
    CHECK_STATUS(tfms3_tabpfn_fit(t, x, N, D, y), TFMS3_NON_FINITE);
    x[5] = 0.5;
    CHECK_STATUS(tfms3_tabpfn_predict(t, xt, M, D, out), TFMS3_INVALID_STATE);
    CHECK_STATUS(tfms3_tabpfn_fit(t, x, N, D, y), TFMS3_OK);
    /* predict */
    double good[M];
    CHECK_STATUS(tfms3_tabpfn_predict(t, xt, M, D, good), TFMS3_OK);
    CHECK_STATUS(tfms3_tabpfn_predict(t, xt, M, D - 1, out), TFMS3_DIMENSION_MISMATCH);
    CHECK_STATUS(tfms3_tabpfn_predict(t, xt, M, D + 1, out), TFMS3_DIMENSION_MISMATCH);
    CHECK_STATUS(tfms3_tabpfn_predict(t, NULL, M, D, out), TFMS3_NULL_POINTER);
    CHECK_STATUS(tfms3_tabpfn_predict(t, xt, M, D, NULL), TFMS3_NULL_POINTER);
    CHECK(strstr(tfms3_last_error_message(), "mean_out is NULL") != NULL, "%s", tfms3_last_error_message());
    CHECK_STATUS(tfms3_tabpfn_predict(t, xt, SIZE_MAX, D, out), TFMS3_INVALID_ARGUMENT);
    double keep = xt[1];
    xt[1] = -INFINITY;
    for (int i = 0; i < M; i++) out[i] = -1.0;
    CHECK_STATUS(tfms3_tabpfn_predict(t, xt, M, D, out), TFMS3_NON_FINITE);
    CHECK_STATUS(tfms3_tabpfn_predict_full(t, xt, M, D, out, NULL, NULL), TFMS3_NON_FINITE);
    CHECK(out[0] == -1.0, "nothing written on failure");
    xt[1] = keep;
    /* a failed fit keeps the previous fit */
    CHECK_STATUS(tfms3_tabpfn_fit(t, x, N, D, y), TFMS3_OK);
    y[0] = NAN;
    CHECK_STATUS(tfms3_tabpfn_fit(t, x, N, D, y), TFMS3_NON_FINITE);
    CHECK_STATUS(tfms3_tabpfn_predict(t, xt, M, D, out), TFMS3_OK);
    CHECK(memcmp(out, good, sizeof good) == 0, "a failed fit keeps the previous fit");
    /* a settings change discards the fit */
    CHECK_STATUS(tfms3_tabpfn_set(t, "random_state", "3"), TFMS3_OK);
    CHECK_STATUS(tfms3_tabpfn_predict(t, xt, M, D, out), TFMS3_INVALID_STATE);
    /* n_features */
    CHECK_STATUS(tfms3_tabpfn_n_features(t, NULL), TFMS3_NULL_POINTER);
    CHECK_STATUS(tfms3_tabpfn_n_features(NULL, NULL), TFMS3_NULL_POINTER);
    tfms3_tabpfn_free(t);
    tfms3_tabpfn_free(NULL);
}

int main(void) {
    test_golden_tiny_model();
    test_shipped_model();
    test_bad_inputs();
    printf("test_tabpfn: %d passed, %d failed\n", passed, failed);
    return failed ? 1 : 0;
}
