/*
 * half_cheetah.c - Gymnasium HalfCheetah-v5 (default arguments) on the MuJoCo C API.
 *   obs (17)  = qpos[1:9], qvel[0:9]
 *   reward    = 1.0 * x_velocity - 0.1 * sum(action^2), x_velocity from qpos[0] (rootx slide)
 *   never terminates; reset noise qpos += U(-0.1, 0.1), qvel += 0.1 * N(0, 1).
 */
#include <math.h>

#include "gym_env.h"

static void hc_position(const mjModel *m, const mjData *d, double xy[2]) {
    (void)m;
    xy[0] = d->qpos[0];
    xy[1] = 0.0;
}

static void hc_observe(const mjModel *m, const mjData *d, double *obs) {
    int k = 0;
    for (int i = 1; i < m->nq; i++) obs[k++] = d->qpos[i];
    for (int i = 0; i < m->nv; i++) obs[k++] = d->qvel[i];
}

static bool hc_healthy(const mjModel *m, const mjData *d) {
    (void)m;
    (void)d;
    return true;
}

static double hc_reward(const mjModel *m, const mjData *d, const double *action, double x_velocity, bool healthy,
                        gym_info *info) {
    (void)d;
    (void)healthy;
    const double forward = 1.0 * x_velocity;
    const double ctrl_cost = 0.1 * gym_sum_squares(action, (size_t)m->nu, -INFINITY, INFINITY);
    info->reward_forward = forward;
    info->reward_ctrl = -ctrl_cost;
    return forward - ctrl_cost;
}

const gym_task gym_task_half_cheetah_v5 = {
    .name = "HalfCheetah-v5",
    .xml_file = "half_cheetah.xml",
    .nq = 9, .nv = 9, .nu = 6, .nbody = 8,
    .obs_dim = 17,
    .frame_skip = 5,
    .reset_noise_scale = 0.1,
    .qvel_noise_uniform = false,
    .has_termination = false,
    .has_y = false,
    .position = hc_position,
    .observe = hc_observe,
    .healthy = hc_healthy,
    .reward = hc_reward,
};
