/* test_threads.c - misuse the header forbids is detected, not undefined (issue 15.4):
 * a second thread calling into an agent while it trains, and callbacks calling back into
 * their own agent (act, train, save, free), all get TFMS3_BUSY and change nothing. */
#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "point_mass.h"
#include "tfms3.h"

#include "check.h"

static tfms3_agent *new_agent(void) {
    tfms3_config c = tfms3_config_default();
    tfms3_config_set(&c, "variant", "td3");
    tfms3_config_set(&c, "hidden_sizes", "32,32");
    tfms3_config_set(&c, "start_steps", "100");
    tfms3_config_set(&c, "batch_size", "32");
    tfms3_agent *a = NULL;
    if (tfms3_agent_new(&c, 1, 1, PM_LOW, PM_HIGH, &a) != TFMS3_OK) exit(1);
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

int main(void) {
    test_second_thread_gets_busy();
    test_reentrant_callbacks_get_busy();
    printf("test_threads: %d passed, %d failed\n", passed, failed);
    return failed ? 1 : 0;
}
