/* test_stream.c - search_mode = stream through the C ABI on the point mass: a host with a
 * single live environment runs TFM-S3 rounds with tfms3_step alone.
 *
 * Checks: rounds happen on schedule; the library never calls an env of its own (none is
 * given, and the point mass counts every reset and step the host makes); the budget is exact
 * (K + T candidates x episodes_per_candidate episodes x 50 steps, counted as search steps);
 * theta* is the best J the host observed; tfms3_search_round is refused in stream mode; a
 * round in progress survives tfms3_save / tfms3_load and goes on identically. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "point_mass.h"
#include "tfms3.h"

#include "check.h"

#define K 4
#define T 3
#define EPC 2

static tfms3_agent *new_agent(void) {
    tfms3_config *c = NULL;
    if (tfms3_config_new(&c) != TFMS3_OK) exit(1);
    const char *kv[][2] = {
        {"seed", "3"}, {"hidden_sizes", "16,16"}, {"start_steps", "200"}, {"batch_size", "32"},
        {"variant", "tfms3"}, {"surrogate", "gp"}, {"search_start", "1000"}, {"search_period", "1500"},
        {"grad_window", "16"}, {"subspace_rank", "4"}, {"context_size", "4"}, {"inner_iters", "3"},
        {"candidates", "32"}, {"trust_radius", "0.5"}, {"sample_sigma", "0.3"},
        {"episodes_per_candidate", "2"}, {"search_mode", "stream"},
    };
    for (size_t i = 0; i < sizeof kv / sizeof kv[0]; i++) {
        if (tfms3_config_set(c, kv[i][0], kv[i][1]) != TFMS3_OK) {
            fprintf(stderr, "config %s: %s\n", kv[i][0], tfms3_last_error_message());
            exit(1);
        }
    }
    tfms3_agent *a = NULL;
    tfms3_status st = tfms3_agent_new(c, 1, 1, PM_LOW, PM_HIGH, &a);
    tfms3_config_free(c);
    if (st != TFMS3_OK) {
        fprintf(stderr, "agent_new: %s\n", tfms3_last_error_message());
        exit(1);
    }
    return a;
}

/* What the host records of a run. */
typedef struct host {
    point_mass pm;
    double obs[1], act[1];
    bool start;
    uint64_t resets, calls, episode;
    /* J per (round, candidate): sum of its episode returns; episodes seen. */
    double sum[8][K + T];
    int eps[8][K + T];
    int max_round;
    /* The phase, round and candidate the current episode belongs to. */
    uint32_t phase, cand;
    uint64_t round;
} host;

/* One tfms3_step call of a co-simulation host. */
static void host_step(tfms3_agent *a, host *h) {
    tfms3_step_info info;
    memset(&info, 0, sizeof info);
    if (h->start) {
        pm_reset(&h->pm, 1000 + h->episode++, h->obs);
        h->resets++;
        tfms3_step(a, h->obs, 1, 0.0, false, false, h->act, 1, &info);
        h->start = false;
        return;
    }
    double r = 0.0;
    bool term = false, trunc = false;
    pm_step(&h->pm, h->act, h->obs, &r, &term, &trunc);
    tfms3_status st = tfms3_step(a, h->obs, 1, r, term, trunc, h->act, 1, &info);
    if (st != TFMS3_OK) {
        fprintf(stderr, "step: %s\n", tfms3_last_error_message());
        exit(1);
    }
    h->calls++;
    if (info.episode_done) {
        h->start = true;
        if (h->phase == TFMS3_PHASE_CANDIDATE && h->round < 8) {
            h->sum[h->round][h->cand] += info.episode_return;
            h->eps[h->round][h->cand]++;
        }
    }
    /* The episode the next transitions belong to (set when a round starts or moves on). */
    if (h->start || info.phase == TFMS3_PHASE_CANDIDATE) {
        h->phase = info.phase;
        h->round = info.round;
        h->cand = info.candidate;
        if ((int)info.round > h->max_round) h->max_round = (int)info.round;
    }
}

static void test_rounds_on_the_stream(void) {
    tfms3_agent *a = new_agent();
    host *h = calloc(1, sizeof *h);
    h->start = true;
    char log[256];
    snprintf(log, sizeof log, "/tmp/tfms3_test_stream_%d.jsonl", (int)getpid());
    remove(log);
    tfms3_search_log_path(a, log);
    /* 1000 + 1500: two rounds due; run until the second has finished. */
    tfms3_stats s;
    for (int i = 0; i < 20000; i++) {
        host_step(a, h);
        tfms3_agent_stats(a, &s);
        if (s.search_rounds == 2 && h->start) break;
    }
    CHECK(s.search_rounds == 2, "rounds %llu", (unsigned long long)s.search_rounds);
    const uint64_t per_round = (K + T) * EPC * 50;
    CHECK(s.search_env_steps == 2 * per_round, "search steps %llu, want %llu",
          (unsigned long long)s.search_env_steps, (unsigned long long)(2 * per_round));
    /* Every env transition the host made is a training or a search step: the library made
     * none of its own (the point mass counts them all). */
    CHECK((uint64_t)h->pm.total_steps == s.env_steps + s.search_env_steps, "env steps %ld vs %llu + %llu",
          h->pm.total_steps, (unsigned long long)s.env_steps, (unsigned long long)s.search_env_steps);
    CHECK(s.env_steps >= 2500 && s.env_steps < 2550, "training steps %llu", (unsigned long long)s.env_steps);
    /* theta* = the best J the host saw, per the round log. */
    FILE *f = fopen(log, "r");
    CHECK(f != NULL, "search log %s", log);
    char *line = malloc(1 << 20);
    int round = 0;
    while (f && fgets(line, 1 << 20, f)) {
        round++;
        double best = -INFINITY;
        for (int c = 0; c < K + T; c++) {
            CHECK(h->eps[round][c] == EPC, "round %d candidate %d: %d episodes", round, c, h->eps[round][c]);
            double j = h->sum[round][c] / EPC;
            if (j > best) best = j;
        }
        const char *p = strstr(line, "\"y_best\":");
        CHECK(p != NULL, "y_best in the log");
        if (p) CHECK(fabs(atof(p + 9) - best) < 1e-9 * fmax(1.0, fabs(best)), "round %d y_best %s vs host %.17g", round, p + 9, best);
        CHECK(strstr(line, "\"search_mode\":\"stream\"") != NULL, "mode in the log");
    }
    if (f) fclose(f);
    CHECK(round == 2, "log lines %d", round);
    free(line);
    remove(log);
    /* tfms3_search_round needs rollout mode. */
    tfms3_env env = pm_env(&h->pm);
    tfms3_search_result res;
    CHECK(tfms3_search_round(a, &env, &res) == TFMS3_INVALID_STATE, "search_round refused");
    CHECK(strstr(tfms3_last_error_message(), "search_mode = stream") != NULL, "%s", tfms3_last_error_message());
    free(h);
    tfms3_agent_free(a);
}

static void test_save_load_mid_round(void) {
    tfms3_agent *a = new_agent();
    host *h = calloc(1, sizeof *h);
    h->start = true;
    /* Into the first round: candidate 2, mid-episode. */
    for (int i = 0; i < 20000; i++) {
        host_step(a, h);
        if (h->max_round == 1 && h->pm.t == 17 && h->eps[1][2] == 1) break;
    }
    CHECK(h->max_round == 1 && h->pm.t == 17, "mid-round");
    char path[256];
    snprintf(path, sizeof path, "/tmp/tfms3_test_stream_%d.tfms3", (int)getpid());
    CHECK(tfms3_save(a, path) == TFMS3_OK, "save: %s", tfms3_last_error_message());
    tfms3_agent *b = NULL;
    CHECK(tfms3_load(path, &b) == TFMS3_OK, "load: %s", tfms3_last_error_message());
    remove(path);
    host *h2 = malloc(sizeof *h2);
    memcpy(h2, h, sizeof *h);
    for (int i = 0; i < 3000; i++) {
        host_step(a, h);
        host_step(b, h2);
    }
    tfms3_stats sa, sb;
    tfms3_agent_stats(a, &sa);
    tfms3_agent_stats(b, &sb);
    CHECK(sa.search_rounds >= 1 && memcmp(&sa, &sb, sizeof sa) == 0, "the same counters after resuming");
    CHECK(h->act[0] == h2->act[0] && h->pm.x == h2->pm.x, "the same actions");
    uint64_t n = tfms3_actor_param_count(a);
    float *pa = malloc(n * sizeof *pa), *pb = malloc(n * sizeof *pb);
    tfms3_get_actor_params(a, pa, n);
    tfms3_get_actor_params(b, pb, n);
    CHECK(memcmp(pa, pb, n * sizeof *pa) == 0, "the same actor");
    free(pa);
    free(pb);
    free(h);
    free(h2);
    tfms3_agent_free(a);
    tfms3_agent_free(b);
}

int main(void) {
    test_rounds_on_the_stream();
    test_save_load_mid_round();
    printf("test_stream: %d passed, %d failed\n", passed, failed);
    return failed ? 1 : 0;
}
