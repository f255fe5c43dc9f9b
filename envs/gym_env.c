/*
 * gym_env.c - machinery shared by the Gymnasium v5 MuJoCo tasks (see gym_env.h).
 */
#ifndef _POSIX_C_SOURCE
#define _POSIX_C_SOURCE 200809L /* open, fstat */
#endif
#include "gym_env.h"
#include "mjcf_loader.h"

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

/** xoshiro256** state (public-domain algorithm by Blackman and Vigna). */
typedef struct gym_rng {
    uint64_t s[4];
    bool has_spare;   /* Box-Muller yields normals in pairs */
    double spare;
} gym_rng;

struct gym_env {
    const gym_task *task;
    mjModel *m;
    mjData *d;
    double *act_low;      /* act_dim */
    double *act_high;     /* act_dim */
    double *scratch_qpos; /* nq: copy kept across mj_forward (quaternion pitfall) */
    double *scratch_qvel; /* nv */
    double *geom_margin0; /* ngeom: margins as loaded from the XML */
    gym_rng rng;
    uint64_t episode_step;
    uint64_t max_episode_steps;
    bool was_reset;
    gym_info info;
    char err[256];
};

/* ---------------------------------------------------------------- RNG */

static uint64_t splitmix64(uint64_t *x) {
    uint64_t z = (*x += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

static uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

static uint64_t rng_next(gym_rng *r) {
    uint64_t *s = r->s;
    const uint64_t result = rotl(s[1] * 5, 7) * 9;
    const uint64_t t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = rotl(s[3], 45);
    return result;
}

static void rng_seed(gym_rng *r, uint64_t seed) {
    uint64_t x = seed;
    for (int i = 0; i < 4; i++) r->s[i] = splitmix64(&x);
    r->has_spare = false;
    r->spare = 0.0;
}

/** Uniform double in [0, 1) with 53 random bits. */
static double rng_uniform01(gym_rng *r) { return (double)(rng_next(r) >> 11) * 0x1.0p-53; }

/** Standard normal via the Box-Muller transform (the second value of each pair is cached). */
static double rng_normal(gym_rng *r) {
    if (r->has_spare) {
        r->has_spare = false;
        return r->spare;
    }
    double u1 = 1.0 - rng_uniform01(r); /* (0, 1]: log is finite */
    double u2 = rng_uniform01(r);
    double rad = sqrt(-2.0 * log(u1));
    double th = 6.283185307179586476925286766559 * u2;
    r->spare = rad * sin(th);
    r->has_spare = true;
    return rad * cos(th);
}

/* ---------------------------------------------------------------- helpers */

static void set_err(gym_env *env, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(env->err, sizeof env->err, fmt, ap);
    va_end(ap);
}

static void write_err(char *err, size_t err_len, const char *fmt, ...) {
    if (!err || err_len == 0) return;
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(err, err_len, fmt, ap);
    va_end(ap);
}

static bool all_finite(const double *x, int n) {
    for (int i = 0; i < n; i++)
        if (!isfinite(x[i])) return false;
    return true;
}

static double clip_sq(double v, double lo, double hi) {
    v = v < lo ? lo : (v > hi ? hi : v);
    return v * v;
}

/* numpy's pairwise_sum (8 accumulators up to 128 elements, halving above). */
double gym_sum_squares(const double *x, size_t n, double lo, double hi) {
    if (n < 8) {
        double res = 0.0;
        for (size_t i = 0; i < n; i++) res += clip_sq(x[i], lo, hi);
        return res;
    }
    if (n <= 128) {
        double r[8];
        for (int j = 0; j < 8; j++) r[j] = clip_sq(x[j], lo, hi);
        size_t i;
        for (i = 8; i < n - (n % 8); i += 8)
            for (int j = 0; j < 8; j++) r[j] += clip_sq(x[i + j], lo, hi);
        double res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for (; i < n; i++) res += clip_sq(x[i], lo, hi);
        return res;
    }
    size_t n2 = n / 2;
    n2 -= n2 % 8;
    return gym_sum_squares(x, n2, lo, hi) + gym_sum_squares(x + n2, n - n2, lo, hi);
}

const gym_task *gym_task_by_name(const char *name) {
    static const gym_task *const all[] = {&gym_task_half_cheetah_v5, &gym_task_ant_v5, &gym_task_humanoid_v5};
    if (!name) return NULL;
    for (size_t i = 0; i < sizeof all / sizeof all[0]; i++)
        if (strcmp(all[i]->name, name) == 0) return all[i];
    return NULL;
}

/* ---------------------------------------------------------------- lifecycle */

gym_env *gym_env_new(const gym_task *task, const char *xml_path, uint64_t seed, char *err, size_t err_len) {
    if (!task || !xml_path) {
        write_err(err, err_len, "gym_env_new: task and xml_path must not be NULL");
        return NULL;
    }
    /* MuJoCo's XML loader opens whatever it is given: a FIFO would block it forever and a
     * file larger than memory makes it throw std::bad_alloc. So the file is checked first, as
     * tfms3 checks a checkpoint: a regular file (opened with O_NONBLOCK, so that a FIFO cannot
     * block here either) of at most GYM_MAX_XML_BYTES. A small file can still need more memory
     * than the process may have: gym_mjcf_load turns the exception into an error message. */
    int fd = open(xml_path, O_RDONLY | O_NONBLOCK | O_CLOEXEC);
    if (fd < 0) {
        write_err(err, err_len, "%s: cannot open '%s': %s", task->name, xml_path, strerror(errno));
        return NULL;
    }
    struct stat sb;
    int st = fstat(fd, &sb);
    close(fd);
    if (st != 0 || !S_ISREG(sb.st_mode)) {
        write_err(err, err_len, "%s: '%s' is not a regular file (a FIFO, device or directory is never loaded)",
                  task->name, xml_path);
        return NULL;
    }
    if ((unsigned long long)sb.st_size > GYM_MAX_XML_BYTES) {
        write_err(err, err_len, "%s: '%s' has %lld bytes, more than the %llu an MJCF file may have", task->name,
                  xml_path, (long long)sb.st_size, (unsigned long long)GYM_MAX_XML_BYTES);
        return NULL;
    }
    char lerr[1000] = "";
    mjModel *m = gym_mjcf_load(xml_path, lerr, (int)sizeof lerr);
    if (!m) {
        write_err(err, err_len, "%s: cannot load '%s': %s", task->name, xml_path, lerr);
        return NULL;
    }
    if (m->nq != task->nq || m->nv != task->nv || m->nu != task->nu || m->nbody != task->nbody) {
        write_err(err, err_len,
                  "%s: '%s' is not this task's model (nq %d nv %d nu %d nbody %d, expected %d %d %d %d)",
                  task->name, xml_path, m->nq, m->nv, m->nu, m->nbody, task->nq, task->nv, task->nu,
                  task->nbody);
        mj_deleteModel(m);
        return NULL;
    }
    gym_env *env = calloc(1, sizeof *env);
    mjData *d = mj_makeData(m);
    double *buf = calloc((size_t)(2 * m->nu + m->nq + m->nv + m->ngeom), sizeof(double));
    if (!env || !d || !buf) {
        write_err(err, err_len, "%s: out of memory", task->name);
        free(env);
        free(buf);
        if (d) mj_deleteData(d);
        mj_deleteModel(m);
        return NULL;
    }
    env->task = task;
    env->m = m;
    env->d = d;
    env->act_low = buf;
    env->act_high = buf + m->nu;
    env->scratch_qpos = buf + 2 * m->nu;
    env->scratch_qvel = env->scratch_qpos + m->nq;
    env->geom_margin0 = env->scratch_qvel + m->nv;
    memcpy(env->geom_margin0, m->geom_margin, sizeof(double) * (size_t)m->ngeom);
    for (int i = 0; i < m->nu; i++) {
        if (m->actuator_ctrllimited[i]) {
            env->act_low[i] = m->actuator_ctrlrange[2 * i];
            env->act_high[i] = m->actuator_ctrlrange[2 * i + 1];
        } else {
            env->act_low[i] = -INFINITY;
            env->act_high[i] = INFINITY;
        }
    }
    env->max_episode_steps = 1000;
    rng_seed(&env->rng, seed);
    env->info.is_healthy = true;
    return env;
}

gym_env *gym_env_new_by_name(const char *name, const char *assets_dir, uint64_t seed, char *err, size_t err_len) {
    const gym_task *task = gym_task_by_name(name);
    if (!task) {
        write_err(err, err_len, "unknown env '%s' (known: HalfCheetah-v5, Ant-v5, Humanoid-v5)",
                  name ? name : "(null)");
        return NULL;
    }
    if (!assets_dir) assets_dir = ".";
    char path[4096];
    int n = snprintf(path, sizeof path, "%s/%s", assets_dir, task->xml_file);
    if (n < 0 || (size_t)n >= sizeof path) {
        write_err(err, err_len, "assets path too long");
        return NULL;
    }
    return gym_env_new(task, path, seed, err, err_len);
}

void gym_env_free(gym_env *env) {
    if (!env) return;
    mj_deleteData(env->d);
    mj_deleteModel(env->m);
    free(env->act_low);
    free(env);
}

const char *gym_env_last_error(const gym_env *env) { return env ? env->err : "env is NULL"; }
const gym_task *gym_env_task(const gym_env *env) { return env ? env->task : NULL; }
uint32_t gym_env_obs_dim(const gym_env *env) { return env ? env->task->obs_dim : 0; }
uint32_t gym_env_act_dim(const gym_env *env) { return env ? (uint32_t)env->m->nu : 0; }
int gym_env_nq(const gym_env *env) { return env ? env->m->nq : 0; }
int gym_env_nv(const gym_env *env) { return env ? env->m->nv : 0; }
const double *gym_env_act_low(const gym_env *env) { return env ? env->act_low : NULL; }
const double *gym_env_act_high(const gym_env *env) { return env ? env->act_high : NULL; }
double gym_env_dt(const gym_env *env) { return env ? env->m->opt.timestep * env->task->frame_skip : 0.0; }
const mjModel *gym_env_model(const gym_env *env) { return env ? env->m : NULL; }
mjData *gym_env_data(gym_env *env) { return env ? env->d : NULL; }

int gym_env_set_max_episode_steps(gym_env *env, uint64_t max_steps) {
    if (!env) return GYM_ERR_NULL;
    env->max_episode_steps = max_steps;
    return GYM_OK;
}

int gym_env_set_margin_compat(gym_env *env, bool on) {
    if (!env) return GYM_ERR_NULL;
    const double f = (on && mj_version() < 230) ? 2.0 : 1.0;
    for (int i = 0; i < env->m->ngeom; i++) env->m->geom_margin[i] = f * env->geom_margin0[i];
    return GYM_OK;
}

void gym_env_seed(gym_env *env, uint64_t seed) {
    if (env) rng_seed(&env->rng, seed);
}

/* ---------------------------------------------------------------- reset / state */

/* qpos/qvel may alias env->scratch_*. */
static void apply_state(gym_env *env, const double *qpos, const double *qvel) {
    const mjModel *m = env->m;
    mjData *d = env->d;
    if (qpos != env->scratch_qpos) memcpy(env->scratch_qpos, qpos, sizeof(double) * (size_t)m->nq);
    memcpy(d->qpos, env->scratch_qpos, sizeof(double) * (size_t)m->nq);
    memcpy(d->qvel, qvel, sizeof(double) * (size_t)m->nv);
    /* na == 0 for these models: no act to reset. */
    mj_forward(m, d);
    /* MuJoCo 2.2.2's mj_forward normalises free-joint quaternions inside d->qpos; gymnasium
     * (on MuJoCo >= 2.3.3) observes the un-normalised values. Write the given qpos back. */
    memcpy(d->qpos, env->scratch_qpos, sizeof(double) * (size_t)m->nq);
}

static void begin_episode(gym_env *env, double *obs_out) {
    env->episode_step = 0;
    env->was_reset = true;
    memset(&env->info, 0, sizeof env->info);
    env->info.x_position = env->d->qpos[0];
    env->info.y_position = env->task->has_y ? env->d->qpos[1] : 0.0;
    env->info.is_healthy = true;
    if (obs_out) env->task->observe(env->m, env->d, obs_out);
}

int gym_env_reset(gym_env *env, double *obs_out) {
    if (!env) return GYM_ERR_NULL;
    const mjModel *m = env->m;
    const double s = env->task->reset_noise_scale;
    mj_resetData(m, env->d);
    /* Same order as gymnasium: all qpos draws, then all qvel draws. */
    for (int i = 0; i < m->nq; i++) env->scratch_qpos[i] = m->qpos0[i] + (-s + 2.0 * s * rng_uniform01(&env->rng));
    for (int i = 0; i < m->nv; i++)
        env->scratch_qvel[i] = env->task->qvel_noise_uniform ? (-s + 2.0 * s * rng_uniform01(&env->rng))
                                                             : s * rng_normal(&env->rng);
    apply_state(env, env->scratch_qpos, env->scratch_qvel);
    begin_episode(env, obs_out);
    return GYM_OK;
}

int gym_env_reset_to_state(gym_env *env, const double *qpos, const double *qvel, double *obs_out) {
    if (!env) return GYM_ERR_NULL;
    if (!qpos || !qvel) {
        set_err(env, "reset_to_state: qpos and qvel must not be NULL");
        return GYM_ERR_NULL;
    }
    if (!all_finite(qpos, env->m->nq) || !all_finite(qvel, env->m->nv)) {
        set_err(env, "reset_to_state: non-finite qpos/qvel");
        return GYM_ERR_NON_FINITE;
    }
    mj_resetData(env->m, env->d);
    apply_state(env, qpos, qvel);
    begin_episode(env, obs_out);
    return GYM_OK;
}

int gym_env_set_state(gym_env *env, const double *qpos, const double *qvel, double *obs_out) {
    if (!env) return GYM_ERR_NULL;
    if (!qpos || !qvel) {
        set_err(env, "set_state: qpos and qvel must not be NULL");
        return GYM_ERR_NULL;
    }
    if (!all_finite(qpos, env->m->nq) || !all_finite(qvel, env->m->nv)) {
        set_err(env, "set_state: non-finite qpos/qvel");
        return GYM_ERR_NON_FINITE;
    }
    apply_state(env, qpos, qvel);
    if (obs_out) env->task->observe(env->m, env->d, obs_out);
    return GYM_OK;
}

int gym_env_get_state(const gym_env *env, double *qpos, double *qvel) {
    if (!env) return GYM_ERR_NULL;
    if (qpos) memcpy(qpos, env->d->qpos, sizeof(double) * (size_t)env->m->nq);
    if (qvel) memcpy(qvel, env->d->qvel, sizeof(double) * (size_t)env->m->nv);
    return GYM_OK;
}

int gym_env_info(const gym_env *env, gym_info *out) {
    if (!env || !out) return GYM_ERR_NULL;
    *out = env->info;
    return GYM_OK;
}

/* ---------------------------------------------------------------- step */

int gym_env_step(gym_env *env, const double *action, double *obs_out, double *reward_out, bool *terminated_out,
                 bool *truncated_out, gym_info *info_out) {
    if (!env) return GYM_ERR_NULL;
    if (!action) {
        set_err(env, "step: action must not be NULL");
        return GYM_ERR_NULL;
    }
    if (!env->was_reset) {
        set_err(env, "step: call reset first");
        return GYM_ERR_NOT_RESET;
    }
    const mjModel *m = env->m;
    mjData *d = env->d;
    for (int i = 0; i < m->nu; i++) {
        if (!isfinite(action[i])) {
            set_err(env, "step: action[%d] is not finite", i);
            return GYM_ERR_NON_FINITE;
        }
    }
    const gym_task *t = env->task;
    double before[2], after[2];
    t->position(m, d, before);
    /* No clipping: MuJoCo clamps the actuator force (ctrllimited), d->ctrl keeps the value. */
    memcpy(d->ctrl, action, sizeof(double) * (size_t)m->nu);
    for (int k = 0; k < t->frame_skip; k++) mj_step(m, d);
    /* Fills cacc, cfrc_int, cfrc_ext (no force sensors in these models). No mj_forward: the
     * position-dependent fields stay one substep behind qpos, as in gymnasium. */
    mj_rnePostConstraint(m, d);
    t->position(m, d, after);
    const double dt = m->opt.timestep * t->frame_skip;

    gym_info info;
    memset(&info, 0, sizeof info);
    info.x_velocity = (after[0] - before[0]) / dt;
    info.y_velocity = (after[1] - before[1]) / dt;
    info.x_position = d->qpos[0];
    info.y_position = t->has_y ? d->qpos[1] : 0.0;
    info.is_healthy = t->healthy(m, d);
    double reward = t->reward(m, d, action, info.x_velocity, info.is_healthy, &info);
    env->episode_step++;
    info.episode_step = env->episode_step;
    env->info = info;

    if (obs_out) t->observe(m, d, obs_out);
    if (reward_out) *reward_out = reward;
    if (terminated_out) *terminated_out = t->has_termination && !info.is_healthy;
    if (truncated_out) *truncated_out = env->max_episode_steps > 0 && env->episode_step >= env->max_episode_steps;
    if (info_out) *info_out = info;
    return GYM_OK;
}

/* ---------------------------------------------------------------- tfms3 adapter */

int gym_env_tfms3_reset(void *user, uint64_t seed, double *obs_out) {
    gym_env *env = user;
    if (!env || !obs_out) return GYM_ERR_NULL;
    gym_env_seed(env, seed);
    return gym_env_reset(env, obs_out);
}

int gym_env_tfms3_step(void *user, const double *action, double *obs_out, double *reward_out, bool *terminated_out,
                       bool *truncated_out) {
    gym_env *env = user;
    if (!env || !action || !obs_out || !reward_out || !terminated_out || !truncated_out) return GYM_ERR_NULL;
    return gym_env_step(env, action, obs_out, reward_out, terminated_out, truncated_out, NULL);
}
