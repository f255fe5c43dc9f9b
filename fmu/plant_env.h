/*
 * plant_env.h: the thin environment interface behind the plant FMUs (plant.c).
 *
 * Gymnasium semantics: reset() starts an episode and writes the first observation; step()
 * applies an action and writes the next observation, the reward and the two episode-end
 * flags (terminated = terminal state, truncated = time limit). Two back ends implement it:
 * plant_mujoco.c (envs/gym_env.h, real MuJoCo) and plant_point_mass.c
 * (envs/point_mass.h). All functions return 0 on success; plant_env_error() says why not.
 */
#ifndef TFMS3_PLANT_ENV_H
#define TFMS3_PLANT_ENV_H
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

typedef struct plant_env plant_env;

/** Parameters of a plant instance (from the FMU's parameters). */
typedef struct plant_params {
    const char *resource_dir; /* the FMU's resources/ folder ("" if unknown) */
    const char *model_path;   /* MJCF file ("" = resources/<task xml>); unused by the point mass */
    uint64_t seed;            /* reset-noise seed */
    uint64_t max_episode_steps; /* TimeLimit (0 = none); unused by the point mass (50) */
} plant_params;

/** Creates the env; NULL on failure with a message in err. obs_dim/act_dim must match. */
plant_env *plant_env_new(const plant_params *p, uint32_t obs_dim, uint32_t act_dim, char *err, size_t err_len);
int plant_env_reset(plant_env *e, double *obs);
int plant_env_step(plant_env *e, const double *action, double *obs, double *reward, bool *terminated,
                   bool *truncated);
const char *plant_env_error(const plant_env *e);
void plant_env_free(plant_env *e);
#endif
