/* C test of the core library through include/tfms3.h and libtfms3.a:
 * TD3 learns the point mass through tfms3_train and through tfms3_step; every bad input
 * gives its status and leaves the agent unchanged; save/load and resume equivalence; issue 33's
 * cases (accepted extremes never give OK with a non-finite action, special files are never
 * written, numbers are never bent). */
#define _POSIX_C_SOURCE 200809L /* mkdtemp, mkfifo */
#include <math.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "point_mass.h"
#include "tfms3.h"

#include "check.h"
#define CHECK_STATUS(expr, want)                                                                  \
    do {                                                                                          \
        tfms3_status s_ = (expr);                                                                 \
        CHECK(s_ == (want), "got %s (%s), want %s", tfms3_status_name(s_),                        \
              s_ ? tfms3_last_error_message() : "", tfms3_status_name(want));                    \
    } while (0)

/* A small td3 configuration; free it with tfms3_config_free. */
static tfms3_config *small_config(uint64_t seed) {
    tfms3_config *c = NULL;
    if (tfms3_config_new(&c) != TFMS3_OK) {
        printf("config_new failed: %s\n", tfms3_last_error_message());
        exit(2);
    }
    char seed_s[32];
    snprintf(seed_s, sizeof seed_s, "%llu", (unsigned long long)seed);
    const char *kv[][2] = {{"variant", "td3"}, {"hidden_sizes", "64,64"}, {"start_steps", "500"},
                           {"batch_size", "64"}, {"lr_actor", "1e-3"}, {"lr_critic", "1e-3"},
                           {"buffer_size", "100000"}, {"seed", seed_s}};
    for (size_t i = 0; i < sizeof kv / sizeof kv[0]; i++) {
        if (tfms3_config_set(c, kv[i][0], kv[i][1]) != TFMS3_OK) {
            printf("config %s: %s\n", kv[i][0], tfms3_last_error_message());
            exit(2);
        }
    }
    return c;
}

static tfms3_agent *new_agent(uint64_t seed) {
    tfms3_config *c = small_config(seed);
    tfms3_agent *a = NULL;
    tfms3_status s = tfms3_agent_new(c, 1, 1, PM_LOW, PM_HIGH, &a);
    tfms3_config_free(c);
    if (s != TFMS3_OK) {
        printf("agent_new failed: %s\n", tfms3_last_error_message());
        exit(2);
    }
    return a;
}

static double optimal_mean(uint64_t seed, int n) {
    double s = 0;
    for (int i = 0; i < n; i++) s += pm_optimal_return(seed + i);
    return s / n;
}

static double initial_mean(uint64_t seed, int n) {
    tfms3_agent *a = new_agent(99);
    point_mass p = {0};
    tfms3_env e = pm_env(&p);
    double m = 0;
    tfms3_evaluate(a, &e, n, seed, &m, NULL);
    tfms3_agent_free(a);
    return m;
}

/* The value of `key` as text (a static buffer: one call at a time). */
static const char *get(const tfms3_config *c, const char *key) {
    static char buf[256];
    buf[0] = 0;
    tfms3_status s = tfms3_config_get(c, key, buf, sizeof buf);
    CHECK(s == TFMS3_OK, "get %s: %s", key, tfms3_last_error_message());
    return buf;
}

static void test_config(void) {
    tfms3_config *c = NULL;
    CHECK_STATUS(tfms3_config_new(&c), TFMS3_OK);
    CHECK(c != NULL, "a handle");
    CHECK(strcmp(get(c, "start_steps"), "25000") == 0 && strcmp(get(c, "batch_size"), "256") == 0 &&
              strcmp(get(c, "hidden_sizes"), "256,256") == 0,
          "defaults");
    CHECK(strcmp(get(c, "gamma"), "0.99") == 0 && strcmp(get(c, "tau"), "0.005") == 0 &&
              strcmp(get(c, "policy_delay"), "2") == 0 && strcmp(get(c, "variant"), "tfms3") == 0,
          "defaults");
    CHECK_STATUS(tfms3_config_validate(c), TFMS3_OK);
    CHECK_STATUS(tfms3_config_set(c, "gamma", "0.98"), TFMS3_OK);
    CHECK(strcmp(get(c, "gamma"), "0.98") == 0, "gamma set: %s", get(c, "gamma"));
    /* Bad values and unknown keys: refused with a message naming the key, nothing changed. */
    CHECK_STATUS(tfms3_config_set(c, "gamma", "2"), TFMS3_INVALID_ARGUMENT);
    CHECK(strstr(tfms3_last_error_message(), "gamma") != NULL, "message names the key: %s",
          tfms3_last_error_message());
    CHECK(strcmp(get(c, "gamma"), "0.98") == 0, "a failed set changes nothing");
    CHECK_STATUS(tfms3_config_set(c, "batch_size", "0"), TFMS3_INVALID_ARGUMENT);
    CHECK_STATUS(tfms3_config_set(c, "batch_size", "-3"), TFMS3_INVALID_ARGUMENT);
    CHECK_STATUS(tfms3_config_set(c, "hidden_sizes", "64,,64"), TFMS3_INVALID_ARGUMENT);
    CHECK_STATUS(tfms3_config_set(c, "variant", "sarsa"), TFMS3_INVALID_ARGUMENT);
    CHECK_STATUS(tfms3_config_set(c, "tabpfn_device", "tpu"), TFMS3_INVALID_ARGUMENT);
    CHECK_STATUS(tfms3_config_set(c, "common_seed", "maybe"), TFMS3_INVALID_ARGUMENT);
    CHECK(strcmp(get(c, "batch_size"), "256") == 0 && strcmp(get(c, "variant"), "tfms3") == 0, "unchanged");
    CHECK_STATUS(tfms3_config_set(c, "bogus_key", "1"), TFMS3_INVALID_ARGUMENT);
    CHECK(strstr(tfms3_last_error_message(), "bogus_key") != NULL, "message names the key");
    char buf[64] = "untouched";
    CHECK_STATUS(tfms3_config_get(c, "bogus_key", buf, sizeof buf), TFMS3_INVALID_ARGUMENT);
    CHECK(strstr(tfms3_last_error_message(), "bogus_key") != NULL && strcmp(buf, "untouched") == 0,
          "get of an unknown key: %s", tfms3_last_error_message());
    /* NULL arguments. */
    CHECK_STATUS(tfms3_config_new(NULL), TFMS3_NULL_POINTER);
    CHECK_STATUS(tfms3_config_set(NULL, "gamma", "1"), TFMS3_NULL_POINTER);
    CHECK(strstr(tfms3_last_error_message(), "cfg") != NULL, "names the argument: %s", tfms3_last_error_message());
    CHECK_STATUS(tfms3_config_set(c, NULL, "1"), TFMS3_NULL_POINTER);
    CHECK_STATUS(tfms3_config_set(c, "gamma", NULL), TFMS3_NULL_POINTER);
    CHECK_STATUS(tfms3_config_get(NULL, "gamma", buf, sizeof buf), TFMS3_NULL_POINTER);
    CHECK_STATUS(tfms3_config_get(c, NULL, buf, sizeof buf), TFMS3_NULL_POINTER);
    CHECK_STATUS(tfms3_config_get(c, "gamma", NULL, 16), TFMS3_NULL_POINTER);
    CHECK_STATUS(tfms3_config_validate(NULL), TFMS3_NULL_POINTER);
    CHECK_STATUS(tfms3_config_to_json(NULL, buf, sizeof buf, NULL), TFMS3_NULL_POINTER);
    tfms3_config *d = (tfms3_config *)&buf; /* not a handle: must be overwritten with NULL */
    CHECK_STATUS(tfms3_config_clone(NULL, &d), TFMS3_NULL_POINTER);
    CHECK(d == NULL, "*cfg_out is NULL after a failed clone");
    CHECK_STATUS(tfms3_config_clone(c, NULL), TFMS3_NULL_POINTER);
    uint64_t bytes = 0;
    CHECK_STATUS(tfms3_memory_bytes(NULL, 3, 1, &bytes), TFMS3_NULL_POINTER);
    CHECK_STATUS(tfms3_memory_bytes(c, 3, 1, NULL), TFMS3_NULL_POINTER);
    CHECK_STATUS(tfms3_memory_bytes(c, 3, 1, &bytes), TFMS3_OK);
    /* sizes tfms3_agent_new refuses are refused here too, never sized */
    CHECK_STATUS(tfms3_memory_bytes(c, 0, 0, &bytes), TFMS3_DIMENSION_MISMATCH);
    CHECK_STATUS(tfms3_memory_bytes(c, 3, 0, &bytes), TFMS3_DIMENSION_MISMATCH);
    CHECK_STATUS(tfms3_memory_bytes(c, (1u << 20) + 1, 1, &bytes), TFMS3_DIMENSION_MISMATCH);
    CHECK(bytes > 1000000, "a million transitions: %llu bytes", (unsigned long long)bytes);
    tfms3_config_free(NULL); /* a no-op */

    CHECK_STATUS(tfms3_config_set(c, "hidden_sizes", "32,16"), TFMS3_OK);
    CHECK(strcmp(get(c, "hidden_sizes"), "32,16") == 0, "get: %s", get(c, "hidden_sizes"));
    CHECK_STATUS(tfms3_config_get(c, "hidden_sizes", buf, 3), TFMS3_INVALID_ARGUMENT);
    size_t need = 0;
    CHECK_STATUS(tfms3_config_to_json(c, NULL, 0, &need), TFMS3_OK);
    CHECK(need > 100, "json size %zu", need);
    char *js = malloc(need);
    CHECK_STATUS(tfms3_config_to_json(c, js, need, NULL), TFMS3_OK);
    CHECK(strstr(js, "\"lr_actor\": 0.0003") != NULL && strstr(js, "\"hidden_sizes\": [32,16]") != NULL,
          "json: %s", js);
    CHECK_STATUS(tfms3_config_to_json(c, js, need - 1, NULL), TFMS3_INVALID_ARGUMENT);
    free(js);

    /* A clone is independent of its source, and both live on after the other is freed. */
    CHECK_STATUS(tfms3_config_clone(c, &d), TFMS3_OK);
    CHECK(d != NULL && d != c, "a new handle");
    CHECK(strcmp(get(d, "hidden_sizes"), "32,16") == 0 && strcmp(get(d, "gamma"), "0.98") == 0, "cloned values");
    CHECK_STATUS(tfms3_config_set(d, "gamma", "0.5"), TFMS3_OK);
    CHECK(strcmp(get(c, "gamma"), "0.98") == 0 && strcmp(get(d, "gamma"), "0.5") == 0, "independent");
    tfms3_config_free(c);
    CHECK(strcmp(get(d, "gamma"), "0.5") == 0, "the clone outlives its source");

    /* Rules across keys: each set succeeds (any order), validate and agent_new refuse. */
    CHECK_STATUS(tfms3_config_set(d, "accept", "validated"), TFMS3_OK);
    CHECK_STATUS(tfms3_config_validate(d), TFMS3_INVALID_ARGUMENT);
    CHECK(strstr(tfms3_last_error_message(), "holdout_episodes") != NULL, "%s", tfms3_last_error_message());
    tfms3_agent *a = (tfms3_agent *)&buf;
    CHECK_STATUS(tfms3_agent_new(d, 1, 1, PM_LOW, PM_HIGH, &a), TFMS3_INVALID_ARGUMENT);
    CHECK(a == NULL, "no agent on error");
    CHECK_STATUS(tfms3_memory_bytes(d, 1, 1, &bytes), TFMS3_INVALID_ARGUMENT);
    CHECK_STATUS(tfms3_config_set(d, "holdout_episodes", "2"), TFMS3_OK);
    CHECK_STATUS(tfms3_config_validate(d), TFMS3_OK);
    tfms3_config_free(d);
    CHECK(strcmp(tfms3_version(), "0.1.0") == 0, "version %s", tfms3_version());
}

/* tfms3_agent_config: a new handle with the values the agent uses; changing it or freeing it
 * leaves the agent alone, and the agent does not see later changes to the config it came from. */
static void test_agent_config(void) {
    tfms3_config *c = small_config(7);
    tfms3_agent *a = NULL;
    CHECK_STATUS(tfms3_agent_new(c, 1, 1, PM_LOW, PM_HIGH, &a), TFMS3_OK);
    CHECK_STATUS(tfms3_config_set(c, "seed", "8"), TFMS3_OK);
    tfms3_config_free(c); /* the agent has its own copy */
    tfms3_config *got = NULL;
    CHECK_STATUS(tfms3_agent_config(a, &got), TFMS3_OK);
    CHECK(got != NULL && strcmp(get(got, "seed"), "7") == 0 && strcmp(get(got, "hidden_sizes"), "64,64") == 0,
          "the agent's values");
    CHECK_STATUS(tfms3_config_set(got, "hidden_sizes", "8"), TFMS3_OK);
    tfms3_config *again = NULL;
    CHECK_STATUS(tfms3_agent_config(a, &again), TFMS3_OK);
    CHECK(strcmp(get(again, "hidden_sizes"), "64,64") == 0, "the agent is unchanged");
    CHECK(again != got, "each call gives a new handle");
    tfms3_config_free(got);
    tfms3_config_free(again);
    got = (tfms3_config *)&a;
    CHECK_STATUS(tfms3_agent_config(NULL, &got), TFMS3_NULL_POINTER);
    CHECK(got == NULL, "*cfg_out is NULL after a failure");
    CHECK_STATUS(tfms3_agent_config(a, NULL), TFMS3_NULL_POINTER);
    tfms3_agent_free(a);
}

/* The layouts the library reports: what ctypes bindings compare their structs with. */
static void test_struct_layouts(void) {
    size_t need = 0;
    CHECK_STATUS(tfms3_struct_layouts(NULL, 0, &need), TFMS3_OK);
    char *js = malloc(need);
    CHECK_STATUS(tfms3_struct_layouts(js, need, NULL), TFMS3_OK);
    char want[128];
    snprintf(want, sizeof want, "\"tfms3_stats\":{\"size\":%zu,", sizeof(tfms3_stats));
    CHECK(strstr(js, want) != NULL, "%s in %s", want, js);
    snprintf(want, sizeof want, "\"tfms3_env\":{\"size\":%zu,", sizeof(tfms3_env));
    CHECK(strstr(js, want) != NULL, "%s in %s", want, js);
    snprintf(want, sizeof want, "\"candidate_return\":%zu}", offsetof(tfms3_step_info, candidate_return));
    CHECK(strstr(js, want) != NULL, "%s in %s", want, js);
    free(js);
}

static void test_agent_new_bad_input(void) {
    tfms3_config *c = small_config(0);
    tfms3_agent *a = NULL;
    double lo[2] = {-1, -1}, hi[2] = {1, 1}, bad[2] = {1, NAN};
    CHECK_STATUS(tfms3_agent_new(c, 3, 2, lo, hi, NULL), TFMS3_NULL_POINTER);
    CHECK_STATUS(tfms3_agent_new(c, 3, 2, NULL, hi, &a), TFMS3_NULL_POINTER);
    CHECK_STATUS(tfms3_agent_new(c, 0, 2, lo, hi, &a), TFMS3_DIMENSION_MISMATCH);
    CHECK_STATUS(tfms3_agent_new(c, 3, 2, lo, bad, &a), TFMS3_NON_FINITE);
    CHECK_STATUS(tfms3_agent_new(c, 3, 2, hi, lo, &a), TFMS3_INVALID_ARGUMENT);
    CHECK(a == NULL, "no agent");
    tfms3_config_free(c);
    CHECK_STATUS(tfms3_agent_new(NULL, 3, 2, lo, hi, &a), TFMS3_OK); /* NULL cfg = defaults */
    CHECK(tfms3_actor_param_count(a) == 3 * 256 + 256 + 256 * 256 + 256 + 256 * 2 + 2, "D");
    /* The defaults (tfms3, surrogate tabpfn) screen with a TabPFN-architecture model from the
     * start: the official weights if installed, else the PFN embedded in the library. */
    size_t need = 0;
    CHECK_STATUS(tfms3_surrogate_weights(a, NULL, 0, &need), TFMS3_OK);
    char w[1024] = {0};
    CHECK(need > 0 && need < sizeof w, "weights JSON size %zu", need);
    CHECK_STATUS(tfms3_surrogate_weights(a, w, sizeof w, NULL), TFMS3_OK);
    CHECK(strstr(w, "\"sha256\":\"") != NULL && (strstr(w, "\"source\":\"shipped\"") || strstr(w, "\"source\":\"official\"")), "%s", w);
    CHECK_STATUS(tfms3_surrogate_weights(NULL, w, sizeof w, NULL), TFMS3_NULL_POINTER);
    tfms3_agent_free(a);
    /* surrogate = gp: no weights; a named checkpoint that is missing fails at creation. */
    tfms3_config *g = small_config(0);
    CHECK_STATUS(tfms3_config_set(g, "surrogate", "gp"), TFMS3_OK);
    CHECK_STATUS(tfms3_agent_new(g, 3, 2, lo, hi, &a), TFMS3_OK);
    CHECK_STATUS(tfms3_surrogate_weights(a, w, sizeof w, NULL), TFMS3_OK);
    CHECK(strcmp(w, "null") == 0, "gp has no weights: %s", w);
    tfms3_agent_free(a);
    a = NULL;
    CHECK_STATUS(tfms3_config_set(g, "surrogate", "tabpfn"), TFMS3_OK);
    CHECK_STATUS(tfms3_config_set(g, "variant", "tfms3"), TFMS3_OK);
    CHECK_STATUS(tfms3_config_set(g, "tabpfn_model", "/nonexistent/x.ckpt"), TFMS3_OK);
    CHECK_STATUS(tfms3_agent_new(g, 3, 2, lo, hi, &a), TFMS3_NOT_FOUND);
    CHECK(a == NULL && strstr(tfms3_last_error_message(), "surrogate = pfn") != NULL, "%s", tfms3_last_error_message());
    tfms3_config_free(g);
    tfms3_agent_free(NULL);
}

/* Learning through tfms3_train. */
static void test_train_learns(void) {
    tfms3_agent *a = new_agent(1);
    point_mass p = {0}, pe = {0};
    tfms3_env e = pm_env(&p), ee = pm_env(&pe);
    double before = initial_mean(1000, 10), opt = optimal_mean(1000, 10), mean = 0, sd = 0;
    CHECK_STATUS(tfms3_train(a, &e, 4000, NULL, NULL), TFMS3_OK);
    CHECK_STATUS(tfms3_evaluate(a, &ee, 10, 1000, &mean, &sd), TFMS3_OK);
    tfms3_stats st;
    tfms3_agent_stats(a, &st);
    printf("tfms3_train: eval return %.3f (optimal %.3f, untrained %.3f), %llu steps, %llu episodes\n", mean, opt,
           before, (unsigned long long)st.env_steps, (unsigned long long)st.episodes);
    CHECK(st.env_steps == 4000 && st.episodes == 80 && st.updates == 3500, "counters %llu %llu %llu",
          (unsigned long long)st.env_steps, (unsigned long long)st.episodes, (unsigned long long)st.updates);
    CHECK(mean > opt - 1.5, "learned: %.3f vs optimal %.3f", mean, opt);
    CHECK(mean > before + 0.9 * (opt - before), "closed 90%% of the gap to the optimum from untrained %.3f", before);
    tfms3_agent_free(a);
}

/* Learning through tfms3_step (host drives the env). */
static void test_step_learns(void) {
    tfms3_agent *a = new_agent(2);
    point_mass p = {0}, pe = {0};
    tfms3_env ee = pm_env(&pe);
    double obs[1], act[1], r = 0;
    bool te = false, tr = false;
    uint64_t ep = 0;
    pm_reset(&p, 500 + ep, obs);
    tfms3_step_info info;
    int calls = 0;
    long steps = 0;
    CHECK_STATUS(tfms3_step(a, obs, 1, 0.0, false, false, act, 1, &info), TFMS3_OK);
    while (steps < 4000) {
        pm_step(&p, act, obs, &r, &te, &tr);
        steps++;
        tfms3_status s = tfms3_step(a, obs, 1, r, te, tr, act, 1, &info);
        calls++;
        if (s != TFMS3_OK) {
            CHECK(0, "step failed: %s", tfms3_last_error_message());
            break;
        }
        if (info.episode_done) {
            CHECK(act[0] == 0.0, "action zeroed at episode end");
            ep++;
            pm_reset(&p, 500 + ep, obs);
            tfms3_step(a, obs, 1, 0.0, false, false, act, 1, &info);
        }
    }
    double mean = 0, opt = optimal_mean(1000, 10);
    CHECK_STATUS(tfms3_evaluate(a, &ee, 10, 1000, &mean, NULL), TFMS3_OK);
    tfms3_stats st;
    tfms3_agent_stats(a, &st);
    printf("tfms3_step: eval return %.3f (optimal %.3f), %llu steps, %llu episodes\n", mean, opt,
           (unsigned long long)st.env_steps, (unsigned long long)st.episodes);
    CHECK(st.env_steps == 4000 && st.episodes == 80, "counters");
    CHECK(mean > opt - 1.5, "learned: %.3f vs optimal %.3f", mean, opt);
    tfms3_agent_free(a);
}

/* Two agents with the same seed; one gets bad calls interleaved: both must stay identical. */
static void test_step_bad_input_changes_nothing(void) {
    tfms3_agent *a = new_agent(3), *b = new_agent(3);
    double obs[1] = {0.5}, nan_obs[1] = {NAN}, inf_obs[1] = {INFINITY}, act_a[1], act_b[1], act2[2];
    tfms3_step_info info;
    CHECK_STATUS(tfms3_step(a, obs, 1, 0, true, false, act_a, 1, &info), TFMS3_INVALID_ARGUMENT);
    tfms3_step(a, obs, 1, 0, false, false, act_a, 1, &info);
    tfms3_step(b, obs, 1, 0, false, false, act_b, 1, &info);
    for (int i = 0; i < 700; i++) {
        obs[0] = 0.9 * sin(i * 0.1);
        CHECK_STATUS(tfms3_step(a, NULL, 1, 0.1, false, false, act_a, 1, NULL), TFMS3_NULL_POINTER);
        CHECK_STATUS(tfms3_step(a, obs, 2, 0.1, false, false, act_a, 1, NULL), TFMS3_DIMENSION_MISMATCH);
        CHECK_STATUS(tfms3_step(a, obs, 1, 0.1, false, false, act2, 2, NULL), TFMS3_DIMENSION_MISMATCH);
        CHECK_STATUS(tfms3_step(a, nan_obs, 1, 0.1, false, false, act_a, 1, NULL), TFMS3_NON_FINITE);
        CHECK_STATUS(tfms3_step(a, inf_obs, 1, 0.1, false, false, act_a, 1, NULL), TFMS3_NON_FINITE);
        CHECK_STATUS(tfms3_step(a, obs, 1, NAN, false, false, act_a, 1, NULL), TFMS3_NON_FINITE);
        CHECK_STATUS(tfms3_step(a, obs, 1, -INFINITY, false, false, act_a, 1, NULL), TFMS3_NON_FINITE);
        CHECK_STATUS(tfms3_step(a, obs, 1, 0.1, false, false, NULL, 1, NULL), TFMS3_NULL_POINTER);
        CHECK_STATUS(tfms3_act(a, nan_obs, 1, act_a, 1), TFMS3_NON_FINITE);
        CHECK_STATUS(tfms3_step(a, obs, 1, 0.1, false, i % 97 == 96, act_a, 1, &info), TFMS3_OK);
        tfms3_step(b, obs, 1, 0.1, false, i % 97 == 96, act_b, 1, NULL);
        if (info.episode_done) {
            tfms3_step(a, obs, 1, 0, false, false, act_a, 1, NULL);
            tfms3_step(b, obs, 1, 0, false, false, act_b, 1, NULL);
        }
        if (act_a[0] != act_b[0]) {
            CHECK(0, "agents diverged at %d", i);
            break;
        }
    }
    uint64_t n = tfms3_actor_param_count(a);
    float *pa = malloc(n * sizeof(float)), *pb = malloc(n * sizeof(float));
    tfms3_get_actor_params(a, pa, n);
    tfms3_get_actor_params(b, pb, n);
    CHECK(memcmp(pa, pb, n * sizeof(float)) == 0, "bit-identical actors");
    CHECK_STATUS(tfms3_get_actor_params(a, pa, n - 1), TFMS3_DIMENSION_MISMATCH);
    pa[3] = NAN;
    CHECK_STATUS(tfms3_set_actor_params(a, pa, n), TFMS3_NON_FINITE);
    free(pa);
    free(pb);
    CHECK_STATUS(tfms3_step(NULL, obs, 1, 0, false, false, act_a, 1, NULL), TFMS3_NULL_POINTER);
    tfms3_agent_free(a);
    tfms3_agent_free(b);
}

static void test_callbacks_failing(void) {
    tfms3_agent *a = new_agent(4);
    point_mass p = {0};
    tfms3_env e = pm_env(&p);
    tfms3_stats st;
    p.fail_step_at = 120;
    CHECK_STATUS(tfms3_train(a, &e, 1000, NULL, NULL), TFMS3_CALLBACK_FAILED);
    tfms3_agent_stats(a, &st);
    CHECK(st.env_steps == 119, "steps kept before the failure: %llu", (unsigned long long)st.env_steps);
    p.fail_step_at = 0;
    p.nan_at = 200;
    CHECK_STATUS(tfms3_train(a, &e, 1000, NULL, NULL), TFMS3_NON_FINITE);
    tfms3_agent_stats(a, &st);
    CHECK(st.env_steps == 198, "NaN transition not stored: %llu", (unsigned long long)st.env_steps);
    p.nan_at = 0;
    p.fail_reset = 1;
    tfms3_episode_reset(a);
    CHECK_STATUS(tfms3_train(a, &e, 10, NULL, NULL), TFMS3_CALLBACK_FAILED);
    double m;
    CHECK_STATUS(tfms3_evaluate(a, &e, 2, 0, &m, NULL), TFMS3_CALLBACK_FAILED);
    p.fail_reset = 0;
    tfms3_env bad = e;
    bad.step = NULL;
    CHECK_STATUS(tfms3_train(a, &bad, 10, NULL, NULL), TFMS3_NULL_POINTER);
    bad = e;
    bad.obs_dim = 2;
    CHECK_STATUS(tfms3_train(a, &bad, 10, NULL, NULL), TFMS3_DIMENSION_MISMATCH);
    CHECK_STATUS(tfms3_train(a, NULL, 10, NULL, NULL), TFMS3_NULL_POINTER);
    CHECK_STATUS(tfms3_evaluate(a, &e, 0, 0, &m, NULL), TFMS3_INVALID_ARGUMENT);
    tfms3_agent_stats(a, &st);
    CHECK(st.env_steps == 198, "bad calls stored nothing");
    tfms3_agent_free(a);
}

static int stop_after_two(void *user, const tfms3_episode_info *info) {
    int *n = (int *)user;
    (*n)++;
    return info->episode >= 2 ? 1 : 0;
}

static void test_episode_callback(void) {
    tfms3_agent *a = new_agent(5);
    point_mass p = {0};
    tfms3_env e = pm_env(&p);
    int n = 0;
    CHECK_STATUS(tfms3_train(a, &e, 1000, stop_after_two, &n), TFMS3_INTERRUPTED);
    tfms3_stats st;
    tfms3_agent_stats(a, &st);
    CHECK(n == 2 && st.env_steps == 100, "stopped after 2 episodes: %d calls, %llu steps", n,
          (unsigned long long)st.env_steps);
    tfms3_agent_free(a);
}

static int files_equal_params(tfms3_agent *a, tfms3_agent *b) {
    uint64_t n = tfms3_actor_param_count(a);
    float *pa = malloc(n * sizeof(float)), *pb = malloc(n * sizeof(float));
    tfms3_get_actor_params(a, pa, n);
    tfms3_get_actor_params(b, pb, n);
    int eq = memcmp(pa, pb, n * sizeof(float)) == 0;
    free(pa);
    free(pb);
    return eq;
}

static void test_save_load_resume(void) {
    char path[256], bad[256];
    snprintf(path, sizeof path, "/tmp/tfms3_test_%d.ckpt", (int)getpid());
    snprintf(bad, sizeof bad, "/tmp/tfms3_test_%d.bad", (int)getpid());
    tfms3_agent *a = new_agent(6);
    point_mass p = {0};
    tfms3_env e = pm_env(&p);
    CHECK_STATUS(tfms3_train(a, &e, 1525, NULL, NULL), TFMS3_OK); /* mid-episode */
    CHECK_STATUS(tfms3_save(a, path), TFMS3_OK);
    point_mass snapshot = p;
    CHECK_STATUS(tfms3_train(a, &e, 1500, NULL, NULL), TFMS3_OK);

    tfms3_agent *b = NULL;
    CHECK_STATUS(tfms3_load(path, &b), TFMS3_OK);
    point_mass q = snapshot;
    tfms3_env eq = pm_env(&q);
    CHECK_STATUS(tfms3_train(b, &eq, 1500, NULL, NULL), TFMS3_OK);
    CHECK(b && files_equal_params(a, b), "resume is bit-identical");
    tfms3_stats sa, sb;
    tfms3_agent_stats(a, &sa);
    tfms3_agent_stats(b, &sb);
    CHECK(memcmp(&sa, &sb, sizeof sa) == 0, "same counters");
    double oa[1] = {0.3}, xa[1], xb[1];
    tfms3_act(a, oa, 1, xa, 1);
    tfms3_act(b, oa, 1, xb, 1);
    CHECK(xa[0] == xb[0], "same action");
    tfms3_agent_free(b);

    /* corrupt files */
    FILE *f = fopen(path, "rb");
    fseek(f, 0, SEEK_END);
    long len = ftell(f);
    fseek(f, 0, SEEK_SET);
    unsigned char *data = malloc(len);
    CHECK(fread(data, 1, len, f) == (size_t)len, "read");
    fclose(f);
    data[len / 2] ^= 0x40;
    f = fopen(bad, "wb");
    fwrite(data, 1, len, f);
    fclose(f);
    b = (tfms3_agent *)1;
    CHECK_STATUS(tfms3_load(bad, &b), TFMS3_CORRUPT_FILE);
    CHECK(b == NULL, "no agent from a corrupt file");
    data[len / 2] ^= 0x40;
    f = fopen(bad, "wb");
    fwrite(data, 1, len / 3, f);
    fclose(f);
    CHECK_STATUS(tfms3_load(bad, &b), TFMS3_CORRUPT_FILE);
    f = fopen(bad, "wb");
    fwrite("hello", 1, 5, f);
    fclose(f);
    CHECK_STATUS(tfms3_load(bad, &b), TFMS3_CORRUPT_FILE);
    free(data);
    CHECK_STATUS(tfms3_load("/nonexistent/dir/x.ckpt", &b), TFMS3_NOT_FOUND);
    CHECK_STATUS(tfms3_save(a, "/nonexistent/dir/x.ckpt"), TFMS3_IO_ERROR);
    CHECK_STATUS(tfms3_load(NULL, &b), TFMS3_NULL_POINTER);
    unlink(path);
    unlink(bad);
    tfms3_agent_free(a);
}

static void test_determinism(void) {
    tfms3_agent *a = new_agent(7), *b = new_agent(7), *c = new_agent(8);
    point_mass p = {0}, q = {0}, r = {0};
    tfms3_env ea = pm_env(&p), eb = pm_env(&q), ec = pm_env(&r);
    tfms3_train(a, &ea, 1200, NULL, NULL);
    tfms3_train(b, &eb, 1200, NULL, NULL);
    tfms3_train(c, &ec, 1200, NULL, NULL);
    CHECK(files_equal_params(a, b), "same seed, same env: bit-identical");
    CHECK(!files_equal_params(a, c), "another seed differs");
    tfms3_agent_free(a);
    tfms3_agent_free(b);
    tfms3_agent_free(c);
}

static void test_search_api_guards(void) {
    CHECK(!tfms3_search_due(NULL), "NULL agent: not due");
    CHECK_STATUS(tfms3_search_log_path(NULL, "x"), TFMS3_NULL_POINTER);
    CHECK(strcmp(tfms3_status_name(12345), "TFMS3_UNKNOWN_STATUS") == 0, "unknown status name");
}

/* The header's version macros against the library it is linked with: a stale or foreign
   header shows here, before any struct layout goes wrong. */
static void test_version_macros(void) {
    char want[64];
    snprintf(want, sizeof want, "%d.%d.%d", TFMS3_VERSION_MAJOR, TFMS3_VERSION_MINOR, TFMS3_VERSION_PATCH);
    CHECK(strcmp(tfms3_version(), want) == 0, "header says %s, library %s", want, tfms3_version());
}

static void test_issue33_extremes_paths_and_numbers(void) {
    tfms3_agent *a = new_agent(7);
    double obs[1] = {0.1}, act[1];
    tfms3_step_info info;
    tfms3_step(a, obs, 1, 0, false, false, act, 1, &info);
    int refused = 0, nan_ok = 0;
    for (int i = 0; i < 2000; i++) {
        double r = -0.1;
        obs[0] = 0.5 * sin(i * 0.05);
        if (i == 800) obs[0] = 3e38; /* finite as a float: accepted at the boundary */
        if (i >= 900 && i < 1000) r = 1e20;
        tfms3_status s = tfms3_step(a, obs, 1, r, false, i % 97 == 96, act, 1, &info);
        if (s == TFMS3_OK) {
            nan_ok += !isfinite(act[0]);
            if (info.episode_done) tfms3_step(a, obs, 1, 0, false, false, act, 1, NULL);
        } else {
            CHECK(s == TFMS3_NON_FINITE, "step %d: %s: %s", i, tfms3_status_name(s), tfms3_last_error_message());
            refused++;
        }
    }
    CHECK(nan_ok == 0, "%d OK statuses with a non-finite action", nan_ok);
    CHECK(refused > 0, "rewards of 1e20 overflow the critic loss: some calls are refused");
    char dir[] = "/tmp/tfms3_c33_XXXXXX", path[64], fifo[64];
    CHECK(mkdtemp(dir) != NULL, "mkdtemp");
    snprintf(path, sizeof path, "%s/a.tfms3", dir);
    snprintf(fifo, sizeof fifo, "%s/fifo", dir);
    CHECK_STATUS(tfms3_save(a, path), TFMS3_OK); /* the state stayed finite */
    CHECK(mkfifo(fifo, 0600) == 0, "mkfifo");
    CHECK_STATUS(tfms3_save(a, fifo), TFMS3_INVALID_ARGUMENT);
    CHECK_STATUS(tfms3_save(a, "/dev/null"), TFMS3_INVALID_ARGUMENT);
    CHECK_STATUS(tfms3_search_log_path(a, fifo), TFMS3_INVALID_ARGUMENT);
    struct stat sb;
    CHECK(stat(fifo, &sb) == 0 && S_ISFIFO(sb.st_mode), "the FIFO is left as it is");
    CHECK(stat("/dev/null", &sb) == 0 && S_ISCHR(sb.st_mode), "/dev/null is left as it is");
    unlink(fifo);
    unlink(path);
    rmdir(dir);
    tfms3_config *c = small_config(1);
    CHECK_STATUS(tfms3_config_set(c, "seed", "18446744073709551616"), TFMS3_INVALID_ARGUMENT);
    CHECK(strcmp(get(c, "seed"), "1") == 0, "a refused seed changes nothing: %s", get(c, "seed"));
    CHECK_STATUS(tfms3_config_set(c, "stream_window", "9223372036854775807"), TFMS3_INVALID_ARGUMENT);
    tfms3_config_free(c);
    tfms3_agent_free(a);
}

int main(void) {
    test_config();
    test_agent_config();
    test_struct_layouts();
    test_agent_new_bad_input();
    test_step_bad_input_changes_nothing();
    test_callbacks_failing();
    test_episode_callback();
    test_determinism();
    test_save_load_resume();
    test_train_learns();
    test_step_learns();
    test_search_api_guards();
    test_version_macros();
    test_issue33_extremes_paths_and_numbers();
    printf("test_core: %d passed, %d failed\n", passed, failed);
    return failed ? 1 : 0;
}
