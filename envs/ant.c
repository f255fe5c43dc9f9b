/*
 * ant.c - Gymnasium Ant-v5 (default arguments) on the MuJoCo C API.
 *   obs (105) = qpos[2:15], qvel[0:14], clip(cfrc_ext[1:14], -1, 1) (13 x 6)
 *   reward    = x_velocity + healthy_reward - 0.5 * sum(action^2) - 5e-4 * sum(clip(cfrc_ext, -1, 1)^2)
 *               x_velocity from the torso body's xpos (one substep behind qpos), healthy_reward 1
 *   healthy   = qpos and qvel all finite and 0.2 <= qpos[2] <= 1.0; terminated = !healthy
 *   reset noise qpos += U(-0.1, 0.1) (quaternion included, not renormalised), qvel += 0.1 * N(0, 1).
 */
#include <math.h>

#include "gym_env.h"

#define ANT_CONTACT_LO (-1.0)
#define ANT_CONTACT_HI 1.0

static void ant_position(const mjModel *m, const mjData *d, double xy[2]) {
    (void)m;
    /* body 1 = "torso" */
    xy[0] = d->xpos[3 * 1 + 0];
    xy[1] = d->xpos[3 * 1 + 1];
}

static double clip(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

static void ant_observe(const mjModel *m, const mjData *d, double *obs) {
    int k = 0;
    for (int i = 2; i < m->nq; i++) obs[k++] = d->qpos[i];
    for (int i = 0; i < m->nv; i++) obs[k++] = d->qvel[i];
    for (int i = 6; i < 6 * m->nbody; i++) obs[k++] = clip(d->cfrc_ext[i], ANT_CONTACT_LO, ANT_CONTACT_HI);
}

static bool ant_healthy(const mjModel *m, const mjData *d) {
    for (int i = 0; i < m->nq; i++)
        if (!isfinite(d->qpos[i])) return false;
    for (int i = 0; i < m->nv; i++)
        if (!isfinite(d->qvel[i])) return false;
    return 0.2 <= d->qpos[2] && d->qpos[2] <= 1.0;
}

static double ant_reward(const mjModel *m, const mjData *d, const double *action, double x_velocity, bool healthy,
                         gym_info *info) {
    const double forward = x_velocity * 1.0;
    const double healthy_reward = healthy ? 1.0 : 0.0;
    const double ctrl_cost = 0.5 * gym_sum_squares(action, (size_t)m->nu, -INFINITY, INFINITY);
    /* all nbody rows, world included (it is zero) */
    const double contact_cost =
        5e-4 * gym_sum_squares(d->cfrc_ext, (size_t)(6 * m->nbody), ANT_CONTACT_LO, ANT_CONTACT_HI);
    info->reward_forward = forward;
    info->reward_ctrl = -ctrl_cost;
    info->reward_contact = -contact_cost;
    info->reward_survive = healthy_reward;
    return (forward + healthy_reward) - (ctrl_cost + contact_cost);
}

const gym_task gym_task_ant_v5 = {
    .name = "Ant-v5",
    .xml_file = "ant.xml",
    .nq = 15, .nv = 14, .nu = 8, .nbody = 14,
    .obs_dim = 105,
    .frame_skip = 5,
    .reset_noise_scale = 0.1,
    .qvel_noise_uniform = false,
    .has_termination = true,
    .has_y = true,
    .position = ant_position,
    .observe = ant_observe,
    .healthy = ant_healthy,
    .reward = ant_reward,
};
