/* test_threads.c - misuse the header forbids is detected, not undefined (issue 15.4):
 * a second thread calling into an agent while it trains, and callbacks calling back into
 * their own agent (act, train, save, free), all get TFMS3_BUSY and change nothing. A
 * configuration, which the header allows to share, serves readers and a writer at once.
 * tfms3_search_round_parallel steps four env instances from the library's own threads
 * (under ThreadSanitizer in test_threads_tsan: no race between instances) and gives the
 * round of one instance, to the bit. */
#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "point_mass.h"
#include "tfms3.h"

#include "check.h"

static tfms3_config *small_config(void) {
    tfms3_config *c = NULL;
    if (tfms3_config_new(&c) != TFMS3_OK) exit(1);
    tfms3_config_set(c, "variant", "td3");
    tfms3_config_set(c, "hidden_sizes", "32,32");
    tfms3_config_set(c, "start_steps", "100");
    tfms3_config_set(c, "batch_size", "32");
    return c;
}

static tfms3_agent *new_agent(void) {
    tfms3_config *c = small_config();
    tfms3_agent *a = NULL;
    tfms3_status st = tfms3_agent_new(c, 1, 1, PM_LOW, PM_HIGH, &a);
    tfms3_config_free(c);
    if (st != TFMS3_OK) exit(1);
    return a;
}

typedef struct shared {
    tfms3_agent *agent;
    atomic_int training;
    atomic_long busy, ok, other;
} shared;

static void *actor_thread(void *p) {
    shared *s = p;
    double obs[1] = {0.3}, act[1];
    while (!atomic_load(&s->training)) {
    }
    while (atomic_load(&s->training)) {
        tfms3_status st = tfms3_act(s->agent, obs, 1, act, 1);
        if (st == TFMS3_BUSY) atomic_fetch_add(&s->busy, 1);
        else if (st == TFMS3_OK) atomic_fetch_add(&s->ok, 1);
        else atomic_fetch_add(&s->other, 1);
    }
    return NULL;
}

static int on_ep_start(void *user, const tfms3_episode_info *info) {
    (void)info;
    atomic_store(&((shared *)user)->training, 1);
    return 0;
}

static void test_second_thread_gets_busy(void) {
    shared s = {.agent = new_agent()};
    point_mass pm = {0};
    tfms3_env env = pm_env(&pm);
    pthread_t th;
    pthread_create(&th, NULL, actor_thread, &s);
    tfms3_status st = tfms3_train(s.agent, &env, 3000, on_ep_start, &s);
    atomic_store(&s.training, 0);
    pthread_join(th, NULL);
    CHECK(st == TFMS3_OK, "train: %s", tfms3_last_error_message());
    CHECK(atomic_load(&s.busy) > 0, "the second thread saw the agent busy");
    CHECK(atomic_load(&s.other) == 0, "no other status");
    tfms3_stats stats;
    CHECK(tfms3_agent_stats(s.agent, &stats) == TFMS3_OK && stats.env_steps == 3000, "training undisturbed");
    double obs[1] = {0.3}, act[1];
    CHECK(tfms3_act(s.agent, obs, 1, act, 1) == TFMS3_OK, "free again after the call");
    tfms3_agent_free(s.agent);
}

typedef struct reenter {
    tfms3_agent *agent;
    tfms3_status act, train, save, stats;
    int calls;
    char path[128];
} reenter;

static int on_ep_reenter(void *user, const tfms3_episode_info *info) {
    (void)info;
    reenter *r = user;
    if (r->calls++) return 0;
    double obs[1] = {0.1}, act[1];
    point_mass pm = {0};
    tfms3_env env = pm_env(&pm);
    tfms3_stats s;
    r->act = tfms3_act(r->agent, obs, 1, act, 1);
    r->train = tfms3_train(r->agent, &env, 10, NULL, NULL);
    r->save = tfms3_save(r->agent, r->path);
    r->stats = tfms3_agent_stats(r->agent, &s);
    tfms3_agent_free(r->agent); /* refused: the agent is in a call */
    return 0;
}

static void test_reentrant_callbacks_get_busy(void) {
    reenter r = {.agent = new_agent()};
    snprintf(r.path, sizeof r.path, "/tmp/tfms3_test_threads_%d.tfms3", (int)getpid());
    remove(r.path);
    point_mass pm = {0};
    tfms3_env env = pm_env(&pm);
    tfms3_status st = tfms3_train(r.agent, &env, 200, on_ep_reenter, &r);
    CHECK(st == TFMS3_OK, "train: %s", tfms3_last_error_message());
    CHECK(r.act == TFMS3_BUSY && r.train == TFMS3_BUSY && r.save == TFMS3_BUSY && r.stats == TFMS3_BUSY,
          "act %d train %d save %d stats %d", r.act, r.train, r.save, r.stats);
    CHECK(access(r.path, F_OK) != 0, "nothing saved");
    tfms3_stats s;
    CHECK(tfms3_agent_stats(r.agent, &s) == TFMS3_OK && s.env_steps == 200, "the agent survived the refused free");
    CHECK(strcmp(tfms3_status_name(TFMS3_BUSY), "TFMS3_BUSY") == 0, "status name");
    tfms3_agent_free(r.agent);
}

/* The config's lock is Rust's (futex-based, not instrumented on a stable toolchain): under
 * ThreadSanitizer it is invisible, and the accesses it orders would be reported as races. */
#if defined(__SANITIZE_THREAD__)
#define UNDER_TSAN 1
#elif defined(__has_feature)
#if __has_feature(thread_sanitizer)
#define UNDER_TSAN 1
#endif
#endif

typedef struct config_user {
    tfms3_config *cfg;
    int writer;
    atomic_long not_ok;
} config_user;

/* The writer sets the seed over and over; readers read it, validate and create agents. */
static void *config_thread(void *p) {
    config_user *u = p;
    char buf[32];
    for (int i = 0; i < 100; i++) {
        tfms3_status st;
        if (u->writer) {
            snprintf(buf, sizeof buf, "%d", i);
            st = tfms3_config_set(u->cfg, "seed", buf);
        } else if (i % 10 == 0) {
            tfms3_agent *a = NULL;
            st = tfms3_agent_new(u->cfg, 1, 1, PM_LOW, PM_HIGH, &a);
            tfms3_agent_free(a);
        } else {
            st = tfms3_config_get(u->cfg, "seed", buf, sizeof buf);
            if (st == TFMS3_OK) st = tfms3_config_validate(u->cfg);
        }
        if (st != TFMS3_OK) atomic_fetch_add(&u->not_ok, 1);
    }
    return NULL;
}

static void test_shared_config(void) {
    tfms3_config *c = small_config();
    config_user u[4];
    pthread_t th[4];
    for (int i = 0; i < 4; i++) {
        u[i].cfg = c;
        u[i].writer = i == 0;
        atomic_init(&u[i].not_ok, 0);
        pthread_create(&th[i], NULL, config_thread, &u[i]);
    }
    long not_ok = 0;
    for (int i = 0; i < 4; i++) {
        pthread_join(th[i], NULL);
        not_ok += atomic_load(&u[i].not_ok);
    }
    CHECK(not_ok == 0, "%ld calls on a shared config failed (never TFMS3_BUSY)", not_ok);
    char buf[32];
    CHECK(tfms3_config_get(c, "seed", buf, sizeof buf) == TFMS3_OK && strcmp(buf, "99") == 0, "last set: %s", buf);
    tfms3_config_free(c);
}

/* A point mass that remembers whether a thread other than the test's stepped it. */
typedef struct pm_traced {
    point_mass pm;
    pthread_t main_thread;
    int foreign_steps;
} pm_traced;

static int traced_reset(void *user, uint64_t seed, double *obs) {
    return pm_reset(&((pm_traced *)user)->pm, seed, obs);
}

static int traced_step(void *user, const double *a, double *obs, double *r, bool *term, bool *trunc) {
    pm_traced *p = user;
    if (!pthread_equal(pthread_self(), p->main_thread)) p->foreign_steps++;
    /* A step that takes time, like a simulator's: every library thread gets work. */
    struct timespec nap = {0, 100000};
    nanosleep(&nap, NULL);
    return pm_step(&p->pm, a, obs, r, term, trunc);
}

static tfms3_agent *search_agent(void) {
    tfms3_config *c = small_config();
    tfms3_config_set(c, "variant", "tfms3");
    tfms3_config_set(c, "surrogate", "gp");
    tfms3_config_set(c, "search_start", "1000000");
    tfms3_config_set(c, "grad_window", "8");
    tfms3_config_set(c, "subspace_rank", "3");
    tfms3_config_set(c, "context_size", "6");
    tfms3_config_set(c, "inner_iters", "2");
    tfms3_config_set(c, "candidates", "32");
    tfms3_config_set(c, "holdout_episodes", "2");
    tfms3_agent *a = NULL;
    if (tfms3_agent_new(c, 1, 1, PM_LOW, PM_HIGH, &a) != TFMS3_OK) exit(1);
    tfms3_config_free(c);
    point_mass pm;
    memset(&pm, 0, sizeof pm);
    tfms3_env e = pm_env(&pm);
    if (tfms3_train(a, &e, 400, NULL, NULL) != TFMS3_OK) exit(1);
    return a;
}

static void test_parallel_search_round(void) {
    tfms3_agent *one = search_agent(), *par = search_agent();
    point_mass pm;
    memset(&pm, 0, sizeof pm);
    tfms3_env e = pm_env(&pm);
    tfms3_search_result r1, r4;
    CHECK(tfms3_search_round(one, &e, &r1) == TFMS3_OK, "%s", tfms3_last_error_message());
    pm_traced inst[4];
    tfms3_env envs[4];
    memset(inst, 0, sizeof inst);
    for (int i = 0; i < 4; i++) {
        inst[i].main_thread = pthread_self();
        envs[i] = pm_env(&inst[i].pm);
        envs[i].user = &inst[i];
        envs[i].reset = traced_reset;
        envs[i].step = traced_step;
    }
    tfms3_env shared[2] = {envs[0], envs[0]};
    CHECK(tfms3_search_round_parallel(par, shared, 2, &r4) == TFMS3_INVALID_ARGUMENT, "shared user pointer");
    CHECK(tfms3_search_round_parallel(par, envs, 4, &r4) == TFMS3_OK, "%s", tfms3_last_error_message());
    CHECK(memcmp(&r1.best_return, &r4.best_return, sizeof(double)) == 0 &&
              memcmp(&r1.holdout_best, &r4.holdout_best, sizeof(double)) == 0 && r1.rollouts == r4.rollouts &&
              r1.env_steps == r4.env_steps,
          "parallel round %.17g (%u rollouts) vs one env %.17g (%u)", r4.best_return, r4.rollouts, r1.best_return,
          r1.rollouts);
    int used = 0;
    for (int i = 0; i < 4; i++) used += inst[i].foreign_steps > 0;
    CHECK(used >= 2, "%d of 4 instances were stepped from library threads", used);
    tfms3_agent_free(one);
    tfms3_agent_free(par);
}

int main(void) {
#ifndef UNDER_TSAN
    test_shared_config();
#endif
    test_second_thread_gets_busy();
    test_reentrant_callbacks_get_busy();
    test_parallel_search_round();
    printf("test_threads: %d passed, %d failed\n", passed, failed);
    return failed ? 1 : 0;
}
