/* plant_point_mass.c: plant_env back end for the 1-D point mass of envs/point_mass.h
 * (known optimum; used by the closed-loop learning test). Episode k (0-based) is reset with
 * seed `seed + 1000003 * k`, like tfms3_train. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "plant_env.h"
#include "point_mass.h"

struct plant_env {
    point_mass pm;
    uint64_t seed, episode;
    char err[256];
};

plant_env *plant_env_new(const plant_params *p, uint32_t obs_dim, uint32_t act_dim, char *err, size_t err_len) {
    if (obs_dim != 1 || act_dim != 1) {
        snprintf(err, err_len, "the point mass has 1 observation and 1 action, the FMU declares %u and %u",
                 obs_dim, act_dim);
        return NULL;
    }
    plant_env *e = calloc(1, sizeof *e);
    if (!e) {
        snprintf(err, err_len, "out of memory");
        return NULL;
    }
    e->seed = p->seed;
    return e;
}

int plant_env_reset(plant_env *e, double *obs) {
    int rc = pm_reset(&e->pm, e->seed + 1000003ull * e->episode, obs);
    e->episode++;
    return rc;
}

int plant_env_step(plant_env *e, const double *action, double *obs, double *reward, bool *terminated,
                   bool *truncated) {
    if (!isfinite(action[0])) {
        snprintf(e->err, sizeof e->err, "non-finite action %g", action[0]);
        return -1;
    }
    return pm_step(&e->pm, action, obs, reward, terminated, truncated);
}

const char *plant_env_error(const plant_env *e) { return e->err; }
void plant_env_free(plant_env *e) { free(e); }
