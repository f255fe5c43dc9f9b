/*
 * test_gym_envs.c - conformance and behaviour tests for the C Gymnasium v5 MuJoCo hosts
 * (envs/). Built by make/envs.mk against Debian's MuJoCo 2.2.2 (default) or the
 * mujoco wheel's C library (MUJOCO_DIR=...).
 *
 * usage: test_gym_envs [ASSETS_DIR [GOLDEN_DIR]]   (defaults: build/assets tests/golden/gym)
 *
 * Conformance: each golden file (tests/golden/gym/record.py, gymnasium 1.4.0 on the wheel's
 * MuJoCo) gives the post-reset state and an action sequence; the C env starts from that state,
 * replays the actions and is compared step by step with error = |c - g| / max(1, |g|) over the
 * observation, reward, x_velocity and x_position, and exactly on terminated/truncated.
 *   - same MuJoCo major version as the recording (wheel build): all tasks, all steps <= 1e-9;
 *   - MuJoCo 2.2.x: HalfCheetah <= 1e-6 over 50 steps; Ant and Humanoid must match at the first
 *     step (<= FIRST_STEP_TOL_222) and their drift afterwards is printed, not asserted (contact
 *     margins combine differently in 2.2, see docs/mujoco-c-envs.md).
 * The output ends with "N passed, N failed"; the exit status is non-zero on any failure.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include "gym_env.h"

#define FIRST_STEP_TOL_222 1e-5

static int g_pass, g_fail;

#define CHECK(cond, ...)                                                   \
    do {                                                                   \
        if (cond) {                                                        \
            g_pass++;                                                      \
        } else {                                                           \
            g_fail++;                                                      \
            printf("FAIL %s:%d: ", __FILE__, __LINE__);                    \
            printf(__VA_ARGS__);                                           \
            printf("\n");                                                  \
        }                                                                  \
    } while (0)

static const char *g_assets = "build/assets";
static const char *g_golden = "tests/golden/gym";

static gym_env *make_env(const char *name, uint64_t seed) {
    char err[512];
    gym_env *e = gym_env_new_by_name(name, g_assets, seed, err, sizeof err);
    if (!e) {
        printf("FATAL: cannot create %s: %s\n", name, err);
        exit(2);
    }
    return e;
}

/* ------------------------------------------------------------------ golden file */

typedef struct golden {
    char env[64];
    int nq, nv, nu, obs_dim, steps;
    double *qpos, *qvel, *obs0;
    double *act; /* steps x nu */
    double *obs; /* steps x obs_dim */
    double *rew, *xvel, *xpos;
    int *term, *trunc;
} golden;

static void golden_free(golden *g) {
    free(g->qpos); free(g->qvel); free(g->obs0); free(g->act); free(g->obs);
    free(g->rew); free(g->xvel); free(g->xpos); free(g->term); free(g->trunc);
}

/* Parses exactly n numbers after the tag; returns 0 on success. */
static int parse_nums(const char *s, double *out, int n) {
    char *end;
    for (int i = 0; i < n; i++) {
        out[i] = strtod(s, &end);
        if (end == s) return -1;
        s = end;
    }
    while (*s == ' ' || *s == '\n' || *s == '\r') s++;
    return *s == '\0' ? 0 : -1;
}

static int golden_load(const char *path, golden *g) {
    memset(g, 0, sizeof *g);
    FILE *f = fopen(path, "r");
    if (!f) {
        printf("cannot open golden file %s\n", path);
        return -1;
    }
    char *line = NULL;
    size_t cap = 0;
    int ia = 0, io = 0, ir = 0, ok = 0, bad = 0;
    while (getline(&line, &cap, f) > 0 && !bad) {
        char *sp = strchr(line, ' ');
        if (line[0] == '#' || !sp) continue;
        *sp = '\0';
        const char *tag = line, *rest = sp + 1;
        if (!strcmp(tag, "env")) {
            snprintf(g->env, sizeof g->env, "%s", rest);
            g->env[strcspn(g->env, "\r\n")] = '\0';
        } else if (!strcmp(tag, "dims")) {
            if (sscanf(rest, "%d %d %d %d %d", &g->nq, &g->nv, &g->nu, &g->obs_dim, &g->steps) != 5 || g->nq <= 0 ||
                g->nv <= 0 || g->nu <= 0 || g->obs_dim <= 0 || g->steps <= 0 || g->steps > 100000) {
                bad = 1;
                break;
            }
            size_t S = (size_t)g->steps;
            g->qpos = calloc((size_t)g->nq, sizeof(double));
            g->qvel = calloc((size_t)g->nv, sizeof(double));
            g->obs0 = calloc((size_t)g->obs_dim, sizeof(double));
            g->act = calloc(S * (size_t)g->nu, sizeof(double));
            g->obs = calloc(S * (size_t)g->obs_dim, sizeof(double));
            g->rew = calloc(S, sizeof(double));
            g->xvel = calloc(S, sizeof(double));
            g->xpos = calloc(S, sizeof(double));
            g->term = calloc(S, sizeof(int));
            g->trunc = calloc(S, sizeof(int));
            if (!g->qpos || !g->qvel || !g->obs0 || !g->act || !g->obs || !g->rew || !g->xvel || !g->xpos ||
                !g->term || !g->trunc)
                bad = 1;
        } else if (!g->qpos) {
            continue; /* header lines before dims */
        } else if (!strcmp(tag, "qpos")) {
            bad = parse_nums(rest, g->qpos, g->nq);
        } else if (!strcmp(tag, "qvel")) {
            bad = parse_nums(rest, g->qvel, g->nv);
        } else if (!strcmp(tag, "obs0")) {
            bad = parse_nums(rest, g->obs0, g->obs_dim);
        } else if (!strcmp(tag, "act")) {
            bad = ia >= g->steps || parse_nums(rest, g->act + (size_t)ia * g->nu, g->nu);
            ia++;
        } else if (!strcmp(tag, "obs")) {
            bad = io >= g->steps || parse_nums(rest, g->obs + (size_t)io * g->obs_dim, g->obs_dim);
            io++;
        } else if (!strcmp(tag, "rew")) {
            double v[5];
            bad = ir >= g->steps || parse_nums(rest, v, 5);
            if (!bad) {
                g->rew[ir] = v[0];
                g->term[ir] = v[1] != 0.0;
                g->trunc[ir] = v[2] != 0.0;
                g->xvel[ir] = v[3];
                g->xpos[ir] = v[4];
            }
            ir++;
        }
    }
    free(line);
    fclose(f);
    ok = !bad && g->qpos && ia == g->steps && io == g->steps && ir == g->steps;
    if (!ok) {
        printf("malformed golden file %s\n", path);
        golden_free(g);
        return -1;
    }
    return 0;
}

static double rel_err(double c, double g) {
    if (isnan(c) || isnan(g)) return (isnan(c) && isnan(g)) ? 0.0 : INFINITY;
    double s = fabs(g) > 1.0 ? fabs(g) : 1.0;
    return fabs(c - g) / s;
}

static double max_rel_err(const double *c, const double *g, int n) {
    double m = 0.0;
    for (int i = 0; i < n; i++) {
        double e = rel_err(c[i], g[i]);
        if (e > m) m = e;
    }
    return m;
}

/* ------------------------------------------------------------------ conformance */

static void test_conformance(const char *name, bool margin_compat) {
    char path[1024];
    snprintf(path, sizeof path, "%s/%s.txt", g_golden, name);
    golden g;
    if (golden_load(path, &g) != 0) {
        CHECK(0, "%s: golden file unusable", name);
        return;
    }
    gym_env *env = make_env(name, 0);
    gym_env_set_margin_compat(env, margin_compat);
    const int fails_before = g_fail;
    CHECK(!strcmp(g.env, name), "golden env id '%s' != '%s'", g.env, name);
    CHECK(g.nq == gym_env_nq(env) && g.nv == gym_env_nv(env) && g.nu == (int)gym_env_act_dim(env) &&
              g.obs_dim == (int)gym_env_obs_dim(env),
          "%s: golden dims do not match the model", name);
    if (g_fail != fails_before) {
        golden_free(&g);
        gym_env_free(env);
        return;
    }
    const bool same_major = mjVERSION_HEADER >= 300; /* golden data come from MuJoCo >= 3 (the wheel) */
    const bool is_cheetah = !strcmp(name, "HalfCheetah-v5");
    const int strict_steps = same_major ? g.steps : (is_cheetah ? (g.steps < 50 ? g.steps : 50) : 1);
    const double tol = same_major ? 1e-9 : (is_cheetah ? 1e-6 : FIRST_STEP_TOL_222);

    double *obs = calloc((size_t)g.obs_dim, sizeof(double));
    int rc = gym_env_reset_to_state(env, g.qpos, g.qvel, obs);
    CHECK(rc == GYM_OK, "%s: reset_to_state rc %d", name, rc);
    double e0 = max_rel_err(obs, g.obs0, g.obs_dim);
    CHECK(e0 <= tol, "%s: reset observation err %.3g > %.1g", name, e0, tol);

    printf("%s%s (MuJoCo %s, %d steps; err = |c-g|/max(1,|g|); strict for %d steps at %.0e):\n", name,
           margin_compat ? " with margin compat" : "", mj_versionString(), g.steps, strict_steps, tol);
    printf("  reset obs_err %.3g\n", e0);
    printf("  step  obs_err     rew_err     xvel_err    term c/g\n");
    double worst_obs = 0, worst_rew = 0;
    int flag_mismatch = 0, first_flag_mismatch = 0;
    for (int k = 0; k < g.steps; k++) {
        double r = 0;
        bool term = false, trunc = false;
        gym_info info;
        rc = gym_env_step(env, g.act + (size_t)k * g.nu, obs, &r, &term, &trunc, &info);
        if (rc != GYM_OK) {
            CHECK(0, "%s: step %d rc %d (%s)", name, k + 1, rc, gym_env_last_error(env));
            break;
        }
        double eo = max_rel_err(obs, g.obs + (size_t)k * g.obs_dim, g.obs_dim);
        double er = rel_err(r, g.rew[k]);
        double ev = rel_err(info.x_velocity, g.xvel[k]);
        double ex = rel_err(info.x_position, g.xpos[k]);
        bool flags_ok = (term == (g.term[k] != 0)) && (trunc == (g.trunc[k] != 0));
        if (!flags_ok && !flag_mismatch++) first_flag_mismatch = k + 1;
        if (k < strict_steps) {
            if (eo > worst_obs) worst_obs = eo;
            if (er > worst_rew) worst_rew = er;
            CHECK(eo <= tol && er <= tol && ev <= tol && ex <= tol,
                  "%s step %d: obs err %.3g, reward err %.3g, x_velocity err %.3g, x_position err %.3g > %.0e", name,
                  k + 1, eo, er, ev, ex, tol);
            CHECK(flags_ok, "%s step %d: terminated/truncated %d/%d, expected %d/%d", name, k + 1, term, trunc,
                  g.term[k], g.trunc[k]);
        }
        int kk = k + 1;
        if (kk <= 5 || kk % 10 == 0 || kk == g.steps)
            printf("  %4d  %-10.3g  %-10.3g  %-10.3g  %d/%d\n", kk, eo, er, ev, term, g.term[k]);
    }
    printf("  worst over strict steps: obs %.3g reward %.3g; terminated/truncated mismatches over all steps: %d",
           worst_obs, worst_rew, flag_mismatch);
    if (flag_mismatch) printf(" (first at step %d)", first_flag_mismatch);
    printf("\n");
    free(obs);
    golden_free(&g);
    gym_env_free(env);
}

/* ------------------------------------------------------------------ termination / truncation */

static void set_z(gym_env *env, double z) { gym_env_data(env)->qpos[2] = z; }

static void test_health_rules(void) {
    gym_env *ant = make_env("Ant-v5", 1), *hum = make_env("Humanoid-v5", 1), *hc = make_env("HalfCheetah-v5", 1);
    const gym_task *ta = gym_env_task(ant), *th = gym_env_task(hum), *tc = gym_env_task(hc);
    const mjModel *ma = gym_env_model(ant), *mh = gym_env_model(hum), *mc = gym_env_model(hc);
    mjData *da = gym_env_data(ant), *dh = gym_env_data(hum), *dc = gym_env_data(hc);
    gym_env_reset(ant, NULL);
    gym_env_reset(hum, NULL);
    gym_env_reset(hc, NULL);

    /* Ant: finite state and 0.2 <= z <= 1.0 (closed interval). */
    const double ant_z[] = {0.19999, 0.2, 0.55, 1.0, 1.00001, -1.0, NAN, INFINITY};
    const bool ant_ok[] = {false, true, true, true, false, false, false, false};
    for (size_t i = 0; i < sizeof ant_z / sizeof ant_z[0]; i++) {
        set_z(ant, ant_z[i]);
        CHECK(ta->healthy(ma, da) == ant_ok[i], "Ant healthy(z=%g) != %d", ant_z[i], ant_ok[i]);
    }
    set_z(ant, 0.5);
    da->qvel[7] = NAN;
    CHECK(!ta->healthy(ma, da), "Ant with NaN qvel must be unhealthy");
    da->qvel[7] = 0.0;
    da->qpos[9] = -INFINITY;
    CHECK(!ta->healthy(ma, da), "Ant with infinite qpos must be unhealthy");
    da->qpos[9] = 0.0;
    CHECK(ta->healthy(ma, da), "Ant with z=0.5 and finite state must be healthy");

    /* Humanoid: 1.0 < z < 2.0 (strict), NaN unhealthy, no finiteness check otherwise. */
    const double hum_z[] = {1.0, 1.00001, 1.4, 1.99999, 2.0, 0.5, NAN};
    const bool hum_ok[] = {false, true, true, true, false, false, false};
    for (size_t i = 0; i < sizeof hum_z / sizeof hum_z[0]; i++) {
        set_z(hum, hum_z[i]);
        CHECK(th->healthy(mh, dh) == hum_ok[i], "Humanoid healthy(z=%g) != %d", hum_z[i], hum_ok[i]);
    }
    set_z(hum, 1.4);
    dh->qvel[3] = NAN;
    CHECK(th->healthy(mh, dh), "Humanoid health looks at z only (gymnasium has no finiteness check)");
    dh->qvel[3] = 0.0;

    set_z(hc, -100.0);
    CHECK(tc->healthy(mc, dc) && !tc->has_termination, "HalfCheetah never terminates");
    gym_env_free(ant);
    gym_env_free(hum);
    gym_env_free(hc);
}

/* Starts from qpos0 with z replaced, takes one zero-action step. */
static void one_step_from_z(const char *name, double z, bool *term, gym_info *info) {
    gym_env *env = make_env(name, 3);
    const mjModel *m = gym_env_model(env);
    double *qpos = calloc((size_t)m->nq, sizeof(double)), *qvel = calloc((size_t)m->nv, sizeof(double));
    double *act = calloc((size_t)m->nu, sizeof(double)), *obs = calloc(gym_env_obs_dim(env), sizeof(double));
    memcpy(qpos, m->qpos0, sizeof(double) * (size_t)m->nq);
    qpos[2] = z;
    gym_env_reset_to_state(env, qpos, qvel, obs);
    double r;
    bool trunc;
    int rc = gym_env_step(env, act, obs, &r, term, &trunc, info);
    CHECK(rc == GYM_OK && !trunc, "%s one step from z=%g: rc %d trunc %d", name, z, rc, trunc);
    free(qpos); free(qvel); free(act); free(obs);
    gym_env_free(env);
}

static void test_termination_flags(void) {
    bool term;
    gym_info info;
    one_step_from_z("Ant-v5", 0.75, &term, &info);
    CHECK(!term && info.is_healthy && info.reward_survive == 1.0, "Ant standing: term %d survive %g", term,
          info.reward_survive);
    one_step_from_z("Ant-v5", 3.0, &term, &info);
    CHECK(term && !info.is_healthy && info.reward_survive == 0.0, "Ant at z=3 (too high): term %d survive %g", term,
          info.reward_survive);
    one_step_from_z("Humanoid-v5", 1.4, &term, &info);
    CHECK(!term && info.reward_survive == 5.0, "Humanoid standing: term %d survive %g", term, info.reward_survive);
    one_step_from_z("Humanoid-v5", 3.0, &term, &info);
    CHECK(term && info.reward_survive == 0.0, "Humanoid at z=3: term %d survive %g", term, info.reward_survive);
    one_step_from_z("Humanoid-v5", 0.6, &term, &info);
    CHECK(term && info.reward_survive == 0.0, "Humanoid at z=0.6 (fallen): term %d survive %g", term,
          info.reward_survive);
}

static void test_truncation(void) {
    gym_env *env = make_env("HalfCheetah-v5", 11);
    double obs[17], act[6] = {0.3, -0.2, 0.1, 0.5, -0.4, 0.2}, r;
    bool term, trunc;
    gym_env_reset(env, obs);
    int early = 0, bad_term = 0, rc_bad = 0;
    for (int k = 1; k <= 1000; k++) {
        act[k % 6] = -act[k % 6];
        if (gym_env_step(env, act, obs, &r, &term, &trunc, NULL) != GYM_OK) rc_bad++;
        if (k < 1000 && trunc) early++;
        if (term) bad_term++;
    }
    CHECK(rc_bad == 0 && early == 0 && trunc, "HalfCheetah: truncated must first be true on step 1000 (early %d, at "
          "1000 %d)", early, trunc);
    CHECK(bad_term == 0, "HalfCheetah terminated %d times", bad_term);
    gym_info info;
    gym_env_info(env, &info);
    CHECK(info.episode_step == 1000, "episode_step %llu", (unsigned long long)info.episode_step);
    gym_env_reset(env, obs);
    gym_env_step(env, act, obs, &r, &term, &trunc, NULL);
    CHECK(!trunc, "after reset the step count restarts");

    gym_env *ant = make_env("Ant-v5", 2);
    double aobs[105], aact[8] = {0};
    gym_env_set_max_episode_steps(ant, 3);
    gym_env_reset(ant, aobs);
    bool t3[3];
    for (int k = 0; k < 3; k++) gym_env_step(ant, aact, aobs, &r, &term, &t3[k], NULL);
    CHECK(!t3[0] && !t3[1] && t3[2], "Ant with max_episode_steps 3: truncated %d %d %d", t3[0], t3[1], t3[2]);
    gym_env_free(ant);
    gym_env_free(env);
}

/* ------------------------------------------------------------------ API behaviour */

static void test_errors(void) {
    char err[512] = "";
    CHECK(gym_env_new_by_name("Hopper-v5", g_assets, 0, err, sizeof err) == NULL && strstr(err, "unknown env"),
          "unknown env name: '%s'", err);
    err[0] = '\0';
    CHECK(gym_env_new(&gym_task_ant_v5, "/nonexistent/ant.xml", 0, err, sizeof err) == NULL && err[0],
          "missing XML must fail with a message");
    char path[1024];
    snprintf(path, sizeof path, "%s/ant.xml", g_assets);
    err[0] = '\0';
    CHECK(gym_env_new(&gym_task_half_cheetah_v5, path, 0, err, sizeof err) == NULL && strstr(err, "not this task"),
          "wrong model for the task: '%s'", err);
    CHECK(gym_env_new(NULL, path, 0, err, sizeof err) == NULL, "NULL task must fail");

    gym_env *env = make_env("Ant-v5", 5);
    double obs[105], act[8] = {0.1, 0.2, 0.3, 0.4, -0.1, -0.2, -0.3, -0.4}, r = 0;
    bool term, trunc;
    CHECK(gym_env_step(env, act, obs, &r, &term, &trunc, NULL) == GYM_ERR_NOT_RESET, "step before reset");
    gym_env_reset(env, obs);
    double q0[15], q1[15];
    gym_env_get_state(env, q0, NULL);
    act[3] = NAN;
    CHECK(gym_env_step(env, act, obs, &r, &term, &trunc, NULL) == GYM_ERR_NON_FINITE, "NaN action rejected");
    act[3] = INFINITY;
    CHECK(gym_env_tfms3_step(env, act, obs, &r, &term, &trunc) != 0, "adapter rejects an infinite action");
    gym_env_get_state(env, q1, NULL);
    CHECK(!memcmp(q0, q1, sizeof q0), "rejected action leaves the state unchanged");
    gym_info info;
    gym_env_info(env, &info);
    CHECK(info.episode_step == 0 && strstr(gym_env_last_error(env), "not finite"), "no step counted; error '%s'",
          gym_env_last_error(env));
    CHECK(gym_env_step(env, NULL, obs, &r, &term, &trunc, NULL) == GYM_ERR_NULL, "NULL action");
    CHECK(gym_env_tfms3_reset(NULL, 0, obs) != 0 && gym_env_tfms3_step(env, act, NULL, &r, &term, &trunc) != 0,
          "adapter NULL checks");
    act[3] = 0.4;
    CHECK(gym_env_step(env, act, NULL, NULL, NULL, NULL, NULL) == GYM_OK, "NULL outputs are allowed");
    double badq[15];
    memcpy(badq, q0, sizeof badq);
    badq[4] = NAN;
    CHECK(gym_env_reset_to_state(env, badq, badq, obs) == GYM_ERR_NON_FINITE, "non-finite state rejected");
    gym_env_free(env);
    gym_env_free(NULL);
}

/* Unclipped actions: d->ctrl keeps the value, MuJoCo clamps the force; different from a clipped action's
 * ctrl cost but the same physics. */
static void test_no_clipping(void) {
    gym_env *a = make_env("HalfCheetah-v5", 4), *b = make_env("HalfCheetah-v5", 4);
    double oa[17], ob[17], ra, rb;
    gym_env_reset(a, oa);
    gym_env_reset(b, ob);
    double big[6] = {2, -3, 1.5, 0, 0, 0}, clipped[6] = {1, -1, 1, 0, 0, 0};
    gym_env_step(a, big, oa, &ra, NULL, NULL, NULL);
    gym_env_step(b, clipped, ob, &rb, NULL, NULL, NULL);
    CHECK(gym_env_data(a)->ctrl[0] == 2.0, "ctrl keeps the unclipped value");
    CHECK(!memcmp(oa, ob, sizeof oa), "MuJoCo clamps the force: same physics as the clipped action");
    double dctrl = -0.1 * (4 + 9 + 2.25) + 0.1 * (1 + 1 + 1);
    CHECK(fabs((ra - rb) - dctrl) < 1e-12, "ctrl cost uses the unclipped action (%.17g vs %.17g)", ra - rb, dctrl);
    const double *lo = gym_env_act_low(a), *hi = gym_env_act_high(a);
    CHECK(lo[0] == -1.0 && hi[5] == 1.0, "HalfCheetah action bounds [-1, 1]");
    gym_env_free(a);
    gym_env_free(b);
    gym_env *h = make_env("Humanoid-v5", 4);
    CHECK(gym_env_act_low(h)[0] == -0.4 && gym_env_act_high(h)[16] == 0.4, "Humanoid action bounds [-0.4, 0.4]");
    CHECK(fabs(gym_env_dt(h) - 0.015) < 1e-15, "Humanoid dt 0.015");
    gym_env_free(h);
}

static void test_reset_noise(void) {
    const char *names[] = {"HalfCheetah-v5", "Ant-v5", "Humanoid-v5"};
    const double scale[] = {0.1, 0.1, 0.01};
    for (int t = 0; t < 3; t++) {
        gym_env *env = make_env(names[t], 42);
        const mjModel *m = gym_env_model(env);
        const int nq = m->nq, nv = m->nv, N = 400;
        double q[32], v[32], sq = 0, sv = 0, sv2 = 0, maxq = 0, maxv = 0;
        for (int n = 0; n < N; n++) {
            gym_env_reset(env, NULL);
            gym_env_get_state(env, q, v);
            for (int i = 0; i < nq; i++) {
                double e = q[i] - m->qpos0[i];
                sq += e;
                if (fabs(e) > maxq) maxq = fabs(e);
            }
            for (int i = 0; i < nv; i++) {
                sv += v[i];
                sv2 += v[i] * v[i];
                if (fabs(v[i]) > maxv) maxv = fabs(v[i]);
            }
        }
        const double s = scale[t];
        double mean_q = sq / (N * nq), std_v = sqrt(sv2 / (N * nv) - (sv / (N * nv)) * (sv / (N * nv)));
        CHECK(maxq <= s && maxq > 0.95 * s && fabs(mean_q) < 0.05 * s, "%s qpos noise U(-%g,%g): max %g mean %g",
              names[t], s, s, maxq, mean_q);
        if (t == 2) {
            /* uniform: std = s / sqrt(3) */
            CHECK(maxv <= s && fabs(std_v - s / sqrt(3.0)) < 0.05 * s, "Humanoid qvel noise uniform: max %g std %g",
                  maxv, std_v);
        } else {
            CHECK(maxv > 2.5 * s && fabs(std_v - s) < 0.05 * s, "%s qvel noise %g*N(0,1): max %g std %g", names[t],
                  s, maxv, std_v);
        }
        /* Reseeding reproduces the reset; the tfms3 adapter reseeds with its seed argument. */
        double o1[348], o2[348], o3[348];
        gym_env_seed(env, 9);
        gym_env_reset(env, o1);
        gym_env_reset(env, o3);
        CHECK(gym_env_tfms3_reset(env, 9, o2) == 0 && !memcmp(o1, o2, sizeof(double) * gym_env_obs_dim(env)) &&
                  memcmp(o1, o3, sizeof(double) * gym_env_obs_dim(env)),
              "%s: seeded resets reproducible, consecutive resets differ", names[t]);
        gym_env_free(env);
    }
}

/* The reset observation keeps the un-normalised free-joint quaternion. */
static void test_quaternion_kept(void) {
    gym_env *env = make_env("Ant-v5", 0);
    const mjModel *m = gym_env_model(env);
    double qpos[15], qvel[14] = {0}, obs[105];
    memcpy(qpos, m->qpos0, sizeof qpos);
    qpos[3] = 0.9;
    qpos[4] = 0.05; /* |q| != 1 */
    gym_env_reset_to_state(env, qpos, qvel, obs);
    CHECK(obs[1] == 0.9 && obs[2] == 0.05, "reset obs keeps the un-normalised quaternion (%.17g %.17g)", obs[1],
          obs[2]);
    double act[8] = {0};
    gym_env_step(env, act, obs, NULL, NULL, NULL, NULL);
    double n2 = obs[1] * obs[1] + obs[2] * obs[2] + obs[3] * obs[3] + obs[4] * obs[4];
    CHECK(fabs(n2 - 1.0) < 1e-9, "the physics step normalises the quaternion (|q|^2 = %.17g)", n2);
    gym_env_free(env);
}

/* Two instances in one process do not share state: an interleaved run equals a solo run bit for bit. */
static void test_independence(void) {
    const char *names[] = {"HalfCheetah-v5", "Ant-v5", "Humanoid-v5"};
    for (int t = 0; t < 3; t++) {
        gym_env *a = make_env(names[t], 21), *b = make_env(names[t], 21), *c = make_env(names[t], 21);
        const uint32_t od = gym_env_obs_dim(a), ad = gym_env_act_dim(a);
        double *oa = calloc(od, sizeof(double)), *ob = calloc(od, sizeof(double)), *oc = calloc(od, sizeof(double));
        double act[32], other[32], ra = 0, rc = 0;
        gym_env_reset(a, oa);
        gym_env_reset(b, ob);
        CHECK(!memcmp(oa, ob, od * sizeof(double)), "%s: same seed, same reset obs", names[t]);
        gym_env_reset(b, ob); /* b's RNG moves on, a's must not be affected */
        gym_env_reset(c, oc);
        CHECK(!memcmp(oa, oc, od * sizeof(double)), "%s: a reset of another instance does not move this RNG",
              names[t]);
        int same = 1;
        for (int k = 0; k < 20; k++) {
            for (uint32_t i = 0; i < ad; i++) {
                act[i] = 0.3 * sin(0.7 * k + i);
                other[i] = -0.5 * cos(1.3 * k + 2 * i);
            }
            gym_env_step(a, act, oa, &ra, NULL, NULL, NULL);
            gym_env_step(b, other, ob, NULL, NULL, NULL, NULL);
            gym_env_step(c, act, oc, &rc, NULL, NULL, NULL);
            if (memcmp(oa, oc, od * sizeof(double)) || ra != rc) same = 0;
        }
        CHECK(same, "%s: interleaved instance matches the solo instance bit for bit", names[t]);
        CHECK(memcmp(oa, ob, od * sizeof(double)), "%s: different actions give different states", names[t]);
        free(oa); free(ob); free(oc);
        gym_env_free(a); gym_env_free(b); gym_env_free(c);
    }
    /* a different seed gives a different start */
    gym_env *x = make_env("Ant-v5", 1), *y = make_env("Ant-v5", 2);
    double ox[105], oy[105];
    gym_env_reset(x, ox);
    gym_env_reset(y, oy);
    CHECK(memcmp(ox, oy, sizeof ox), "different seeds give different resets");
    gym_env_free(x);
    gym_env_free(y);
}

/* The reset observation's cfrc_ext part is 0, also after a previous episode (mj_resetData clears it,
 * mj_forward does not compute it). */
static void test_reset_clears_contact_forces(void) {
    gym_env *h = make_env("Humanoid-v5", 6), *a = make_env("Ant-v5", 6);
    double oh[348], oa[105], ah[17] = {0}, aa[8] = {0};
    gym_env_reset(h, oh);
    gym_env_reset(a, oa);
    for (int k = 0; k < 30; k++) {
        gym_env_step(h, ah, oh, NULL, NULL, NULL, NULL);
        gym_env_step(a, aa, oa, NULL, NULL, NULL, NULL);
    }
    double sh = 0, sa = 0;
    for (int i = 270; i < 348; i++) sh += fabs(oh[i]);
    for (int i = 27; i < 105; i++) sa += fabs(oa[i]);
    CHECK(sh > 0 && sa > 0, "contact forces are non-zero while standing/lying on the floor (%g %g)", sh, sa);
    gym_env_reset(h, oh);
    gym_env_reset(a, oa);
    sh = sa = 0;
    for (int i = 270; i < 348; i++) sh += fabs(oh[i]);
    for (int i = 27; i < 105; i++) sa += fabs(oa[i]);
    CHECK(sh == 0 && sa == 0, "reset observation has zero cfrc_ext (%g %g)", sh, sa);
    gym_env_free(h);
    gym_env_free(a);
}

static void test_margin_compat(void) {
    gym_env *env = make_env("Ant-v5", 0);
    const mjModel *m = gym_env_model(env);
    const double want = mj_version() < 230 ? 0.02 : 0.01;
    gym_env_set_margin_compat(env, true);
    int ok = 1;
    for (int i = 0; i < m->ngeom; i++) ok &= fabs(m->geom_margin[i] - want) < 1e-15;
    CHECK(ok, "margin compat on: every Ant geom margin %g", want);
    gym_env_set_margin_compat(env, false);
    ok = 1;
    for (int i = 0; i < m->ngeom; i++) ok &= m->geom_margin[i] == 0.01;
    CHECK(ok, "margin compat off restores the XML margins");
    CHECK(gym_env_set_margin_compat(NULL, true) == GYM_ERR_NULL, "margin compat NULL env");
    gym_env_free(env);
}

/* get_state/set_state round trip (gymnasium's set_state: no data reset, step count kept). */
static void test_state_roundtrip(void) {
    gym_env *env = make_env("HalfCheetah-v5", 8);
    double q[9], v[9], o0[17], o1[17], act[6] = {0.5, -0.5, 0.25, -0.25, 0.1, -0.1};
    gym_env_reset(env, o0);
    gym_env_get_state(env, q, v);
    for (int k = 0; k < 7; k++) gym_env_step(env, act, o1, NULL, NULL, NULL, NULL);
    CHECK(memcmp(o0, o1, sizeof o0), "stepping changes the observation");
    CHECK(gym_env_set_state(env, q, v, o1) == GYM_OK && !memcmp(o0, o1, sizeof o0),
          "set_state restores the observation");
    gym_info info;
    gym_env_info(env, &info);
    CHECK(info.episode_step == 7, "set_state keeps the step count (%llu)", (unsigned long long)info.episode_step);
    double q2[9];
    gym_env_get_state(env, q2, NULL);
    CHECK(!memcmp(q, q2, sizeof q), "get_state returns what set_state set");
    CHECK(gym_env_set_state(env, NULL, v, NULL) == GYM_ERR_NULL, "set_state NULL qpos");
    gym_env_free(env);
}

/* MuJoCo's XML loader throws std::bad_alloc when a model needs more memory than the process may
 * have (issue 33, req. 3). Uncaught, it unwound through gym_env_new into a C caller and the
 * process aborted; now gym_env_new returns NULL with a message. A child process caps its address
 * space (RLIMIT_AS) 64 MiB above what it uses and loads an 8 MB MJCF of 100,000 bodies, which
 * is under GYM_MAX_XML_BYTES but needs far more than 64 MiB to parse. */
static void test_loader_exception_is_an_error(void) {
#if defined(__SANITIZE_ADDRESS__)
    printf("  loader exception: not run under AddressSanitizer (its shadow memory needs the address "
           "space that RLIMIT_AS caps); the plain and wheel builds run it\n");
    return;
#else
    char path[] = "/tmp/tfms3_big_mjcf_XXXXXX";
    int fd = mkstemp(path);
    FILE *f = fd >= 0 ? fdopen(fd, "w") : NULL;
    CHECK(f != NULL, "temporary MJCF file");
    if (!f) return;
    fputs("<mujoco><worldbody>\n", f);
    for (int i = 0; i < 100000; i++)
        fprintf(f, "<body name=\"b%d\" pos=\"0 0 %g\"><geom type=\"sphere\" size=\"0.1\"/></body>\n", i, 0.01 * i);
    fputs("</worldbody></mujoco>\n", f);
    fclose(f);
    int pipefd[2];
    CHECK(pipe(pipefd) == 0, "pipe");
    fflush(stdout);
    pid_t pid = fork();
    if (pid == 0) {
        close(pipefd[0]);
        long pages = 0;
        FILE *st = fopen("/proc/self/statm", "r");
        if (!st || fscanf(st, "%ld", &pages) != 1) _exit(3);
        fclose(st);
        rlim_t cap = (rlim_t)pages * (rlim_t)sysconf(_SC_PAGESIZE) + ((rlim_t)64 << 20);
        struct rlimit r = {cap, cap};
        if (setrlimit(RLIMIT_AS, &r) != 0) _exit(4);
        char err[512] = "";
        gym_env *env = gym_env_new(&gym_task_half_cheetah_v5, path, 0, err, sizeof err);
        if (write(pipefd[1], err, strlen(err)) < 0) _exit(5);
        _exit(env == NULL ? 0 : 6);
    }
    close(pipefd[1]);
    char msg[512] = "";
    ssize_t n = read(pipefd[0], msg, sizeof msg - 1);
    msg[n > 0 ? n : 0] = '\0';
    close(pipefd[0]);
    int status = 0;
    waitpid(pid, &status, 0);
    unlink(path);
    CHECK(WIFEXITED(status) && WEXITSTATUS(status) == 0,
          "a model needing more memory than allowed: gym_env_new returns NULL, the process lives "
          "(exit %d, signal %d)", WIFEXITED(status) ? WEXITSTATUS(status) : -1, WIFSIGNALED(status) ? WTERMSIG(status) : 0);
    /* 2.2.2's loader throws (our catch names it); the 4.x wheel's catches it itself and reports
     * a parse error. Either way the message says the model was not loaded, and why. */
    const char *why = strstr(msg, "cannot load");
    CHECK(why && strchr(why, ':') && strlen(strchr(why, ':')) > 2, "the error says why the model was not loaded: '%s'", msg);
#endif
}

static void test_pairwise_sum(void) {
    double x[300];
    for (int i = 0; i < 300; i++) x[i] = (i % 7 - 3) * 0.25;
    double plain = 0, clipped = 0;
    for (int i = 0; i < 300; i++) {
        plain += x[i] * x[i];
        double c = x[i] > 0.5 ? 0.5 : (x[i] < -0.5 ? -0.5 : x[i]);
        clipped += c * c;
    }
    CHECK(gym_sum_squares(x, 300, -INFINITY, INFINITY) == plain, "sum of squares (exact in binary)");
    CHECK(gym_sum_squares(x, 300, -0.5, 0.5) == clipped, "clipped sum of squares");
    CHECK(gym_sum_squares(x, 0, -1, 1) == 0.0, "empty sum");
}

/* MuJoCo warnings (e.g. 4.x's settotalmass deprecation) go to stdout instead of MUJOCO_LOG.TXT. */
static void quiet_warning(const char *msg) { printf("mujoco warning: %s\n", msg); }

int main(int argc, char **argv) {
    mju_user_warning = quiet_warning;
    if (argc > 1) g_assets = argv[1];
    if (argc > 2) g_golden = argv[2];
    if (mj_version() != mjVERSION_HEADER) {
        printf("FATAL: MuJoCo header %d but library %d\n", mjVERSION_HEADER, mj_version());
        return 2;
    }
    printf("test_gym_envs: MuJoCo %s, assets %s, golden %s\n", mj_versionString(), g_assets, g_golden);
    test_conformance("HalfCheetah-v5", false);
    test_conformance("Ant-v5", false);
    test_conformance("Humanoid-v5", false);
    /* Same checks with gym_env_set_margin_compat (a no-op on MuJoCo >= 2.3; on 2.2 the drift is
     * printed for comparison). */
    test_conformance("Ant-v5", true);
    test_conformance("Humanoid-v5", true);
    test_health_rules();
    test_termination_flags();
    test_truncation();
    test_errors();
    test_no_clipping();
    test_reset_noise();
    test_quaternion_kept();
    test_independence();
    test_state_roundtrip();
    test_margin_compat();
    test_reset_clears_contact_forces();
    test_pairwise_sum();
    test_loader_exception_is_an_error();
    printf("%d passed, %d failed\n", g_pass, g_fail);
    return g_fail ? 1 : 0;
}
