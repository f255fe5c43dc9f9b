/*
 * humanoid.c - Gymnasium Humanoid-v5 (default arguments) on the MuJoCo C API.
 *   obs (348) = qpos[2:24] (22), qvel (23), cinert[1:14] (130), cvel[1:14] (78),
 *               qfrc_actuator[6:23] (17), cfrc_ext[1:14] (78, not clipped)
 *   reward    = 1.25 * x_velocity + healthy_reward - 0.1 * sum(ctrl^2) - min(5e-7 * sum(cfrc_ext^2), 10)
 *               x_velocity from the mass centre sum(body_mass * xipos) / sum(body_mass) (one substep
 *               behind qpos); healthy_reward 5 when healthy, else 0
 *   healthy   = 1.0 < qpos[2] < 2.0 (strict; NaN is unhealthy); terminated = !healthy
 *   reset noise qpos += U(-0.01, 0.01), qvel += U(-0.01, 0.01) (uniform, not normal).
 */
#include <math.h>

#include "gym_env.h"

static void hum_position(const mjModel *m, const mjData *d, double xy[2]) {
    double num[3] = {0.0, 0.0, 0.0}, den = 0.0;
    for (int b = 0; b < m->nbody; b++) {
        const double mass = m->body_mass[b];
        for (int j = 0; j < 3; j++) num[j] += mass * d->xipos[3 * b + j];
        den += mass;
    }
    xy[0] = num[0] / den;
    xy[1] = num[1] / den;
}

static void hum_observe(const mjModel *m, const mjData *d, double *obs) {
    int k = 0;
    for (int i = 2; i < m->nq; i++) obs[k++] = d->qpos[i];
    for (int i = 0; i < m->nv; i++) obs[k++] = d->qvel[i];
    for (int i = 10; i < 10 * m->nbody; i++) obs[k++] = d->cinert[i];
    for (int i = 6; i < 6 * m->nbody; i++) obs[k++] = d->cvel[i];
    for (int i = 6; i < m->nv; i++) obs[k++] = d->qfrc_actuator[i];
    for (int i = 6; i < 6 * m->nbody; i++) obs[k++] = d->cfrc_ext[i];
}

static bool hum_healthy(const mjModel *m, const mjData *d) {
    (void)m;
    return 1.0 < d->qpos[2] && d->qpos[2] < 2.0;
}

static double hum_reward(const mjModel *m, const mjData *d, const double *action, double x_velocity, bool healthy,
                         gym_info *info) {
    (void)action; /* gymnasium reads d->ctrl, which holds the unclipped action */
    const double forward = 1.25 * x_velocity;
    const double healthy_reward = healthy ? 5.0 : 0.0;
    const double ctrl_cost = 0.1 * gym_sum_squares(d->ctrl, (size_t)m->nu, -INFINITY, INFINITY);
    double contact_cost = 5e-7 * gym_sum_squares(d->cfrc_ext, (size_t)(6 * m->nbody), -INFINITY, INFINITY);
    if (contact_cost > 10.0) contact_cost = 10.0;
    info->reward_forward = forward;
    info->reward_ctrl = -ctrl_cost;
    info->reward_contact = -contact_cost;
    info->reward_survive = healthy_reward;
    return (forward + healthy_reward) - (ctrl_cost + contact_cost);
}

const gym_task gym_task_humanoid_v5 = {
    .name = "Humanoid-v5",
    .xml_file = "humanoid.xml",
    .nq = 24, .nv = 23, .nu = 17, .nbody = 14,
    .obs_dim = 348,
    .frame_skip = 5,
    .reset_noise_scale = 0.01,
    .qvel_noise_uniform = true,
    .has_termination = true,
    .has_y = true,
    .position = hum_position,
    .observe = hum_observe,
    .healthy = hum_healthy,
    .reward = hum_reward,
};
