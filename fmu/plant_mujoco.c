/* plant_mujoco.c: plant_env back end for the Gymnasium MuJoCo tasks of envs/
 * (gym_env.h; HalfCheetah-v5, Ant-v5, Humanoid-v5 on the MuJoCo C API). The task comes from
 * the generated fmu_model.h (PLANT_TASK_NAME, PLANT_XML_FILE). */
#include <stdio.h>
#include <stdlib.h>

#include "fmu_common.h"
#include "gym_env.h"
#include "plant_env.h"

struct plant_env {
    gym_env *g;
};

plant_env *plant_env_new(const plant_params *p, uint32_t obs_dim, uint32_t act_dim, char *err, size_t err_len) {
    const gym_task *task = gym_task_by_name(PLANT_TASK_NAME);
    if (!task) {
        snprintf(err, err_len, "unknown task %s", PLANT_TASK_NAME);
        return NULL;
    }
    char path[4096];
    int n = -1;
    /* A path that does not fit is an error: a truncated one would name another file. */
    if (p->model_path && p->model_path[0]) {
        n = snprintf(path, sizeof path, "%s", p->model_path);
    } else if (p->resource_dir && p->resource_dir[0]) {
        n = snprintf(path, sizeof path, "%s/%s", p->resource_dir, PLANT_XML_FILE);
    } else {
        snprintf(err, err_len, "no model_path given and the resource location is unknown");
        return NULL;
    }
    if (n < 0 || (size_t)n >= sizeof path) {
        snprintf(err, err_len, "the MJCF path has %d bytes, more than the %zu a path may have", n, sizeof path - 1);
        return NULL;
    }
    char gerr[512] = "";
    gym_env *g = gym_env_new(task, path, p->seed, gerr, sizeof gerr);
    if (!g) {
        snprintf(err, err_len, "%s: cannot load MJCF '%s': %s", PLANT_TASK_NAME, path, gerr);
        return NULL;
    }
    if (gym_env_obs_dim(g) != obs_dim || gym_env_act_dim(g) != act_dim) {
        snprintf(err, err_len, "%s has %u observations and %u actions, the FMU declares %u and %u", PLANT_TASK_NAME,
                 gym_env_obs_dim(g), gym_env_act_dim(g), obs_dim, act_dim);
        gym_env_free(g);
        return NULL;
    }
    if (gym_env_set_max_episode_steps(g, p->max_episode_steps) != GYM_OK) {
        snprintf(err, err_len, "max_episode_steps: %s", gym_env_last_error(g));
        gym_env_free(g);
        return NULL;
    }
    plant_env *e = calloc(1, sizeof *e);
    if (!e) {
        gym_env_free(g);
        snprintf(err, err_len, "out of memory");
        return NULL;
    }
    e->g = g;
    return e;
}

int plant_env_reset(plant_env *e, double *obs) { return gym_env_reset(e->g, obs); }

int plant_env_step(plant_env *e, const double *action, double *obs, double *reward, bool *terminated,
                   bool *truncated) {
    return gym_env_step(e->g, action, obs, reward, terminated, truncated, NULL);
}

const char *plant_env_error(const plant_env *e) { return gym_env_last_error(e->g); }

void plant_env_free(plant_env *e) {
    if (!e) return;
    gym_env_free(e->g);
    free(e);
}
