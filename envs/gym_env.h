/*
 * gym_env.h - Gymnasium v5 MuJoCo locomotion tasks (HalfCheetah-v5, Ant-v5, Humanoid-v5)
 * reimplemented on the MuJoCo C API (works with Debian's MuJoCo 2.2.2 and with the C library
 * shipped in the `mujoco` 4.x wheel).
 *
 * Semantics follow gymnasium 1.4.0 with default constructor arguments, wrapped by gym.make
 * (TimeLimit with 1000 steps, no action clipping):
 *   - frame_skip 5: one env step = set d->ctrl = action (unclipped; MuJoCo clamps the force
 *     because ctrllimited="true"), 5 x mj_step, then one mj_rnePostConstraint;
 *   - no mj_forward after stepping: xpos/xipos/cinert/cvel/qfrc_actuator/cfrc_ext are read
 *     exactly as the last mj_step left them (one substep behind qpos/qvel), as gymnasium does;
 *   - reset: mj_resetData, qpos0 + noise / zeros + noise, then set_state (copy + mj_forward);
 *     the reset observation keeps the un-normalised free-joint quaternion (MuJoCo 2.2.2's
 *     mj_forward normalises it inside d->qpos, 4.x does not; we write the original back);
 *   - truncated = true on the 1000th step of an episode (configurable), terminated per task.
 * Reset noise comes from this library's own seeded RNG (xoshiro256** seeded by splitmix64,
 * Box-Muller normals), not numpy's PCG64: same distributions, different stream. For bit-level
 * conformance tests set the post-reset state explicitly with gym_env_reset_to_state().
 *
 * Several instances may live in one process; each owns its mjModel and mjData. An instance
 * must not be used from two threads at once; create instances from one thread at a time
 * (MuJoCo's XML parser is not documented as thread-safe). A C++ exception of MuJoCo's XML
 * loader (std::bad_alloc for a model that needs more memory than the process may have) never
 * leaves gym_env_new: it returns NULL with the message (envs/mjcf_loader.cc, so a program that
 * links these files also links the C++ runtime, -lstdc++). MuJoCo reports internal errors
 * through mju_user_error, whose default ends the process; warnings go through
 * mju_user_warning (default: MUJOCO_LOG.TXT and stdout). All functions return GYM_OK (0) on success and
 * a negative gym_status otherwise; gym_env_last_error() describes the last failure of that
 * instance.
 */
#ifndef TFMS3_GYM_ENV_H
#define TFMS3_GYM_ENV_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include <mujoco/mujoco.h>

/** Largest MJCF file gym_env_new loads (the Gymnasium XMLs have about 10 KB); a larger file,
 *  a FIFO, a device or a directory is refused before MuJoCo's loader sees it. */
#define GYM_MAX_XML_BYTES (16u << 20)

#ifdef __cplusplus
extern "C" {
#endif

/** Return codes. */
typedef enum gym_status {
    GYM_OK = 0,
    GYM_ERR_NULL = -1,        /**< a required pointer argument was NULL */
    GYM_ERR_NON_FINITE = -2,  /**< an action (or state) entry is NaN or infinite */
    GYM_ERR_DIMENSION = -3,   /**< array length does not match the model */
    GYM_ERR_LOAD = -4,        /**< the XML could not be loaded or is not the task's model */
    GYM_ERR_NOT_RESET = -5,   /**< step() before the first reset */
    GYM_ERR_ARGUMENT = -6,    /**< unknown task name or invalid option */
    GYM_ERR_NOMEM = -7        /**< allocation failed */
} gym_status;

typedef struct gym_env gym_env;

/** Per-step diagnostics, the same quantities gymnasium returns in `info`. */
typedef struct gym_info {
    double x_position;      /**< qpos[0] after the step */
    double y_position;      /**< qpos[1] after the step (0 for HalfCheetah) */
    double x_velocity;      /**< (x_after - x_before) / dt of the task's tracked point */
    double y_velocity;      /**< same for y (0 for HalfCheetah) */
    double reward_forward;  /**< forward_reward_weight * x_velocity */
    double reward_ctrl;     /**< -ctrl_cost */
    double reward_contact;  /**< -contact_cost (0 for HalfCheetah) */
    double reward_survive;  /**< healthy_reward if healthy else 0 (0 for HalfCheetah) */
    bool is_healthy;        /**< task health predicate after the step (always true for HalfCheetah) */
    uint64_t episode_step;  /**< steps taken since the last reset */
} gym_info;

/**
 * Static description of one task. The three definitions live in half_cheetah.c, ant.c and
 * humanoid.c; gym_env.c holds the machinery they share.
 */
typedef struct gym_task {
    const char *name;          /**< Gymnasium id, e.g. "HalfCheetah-v5" */
    const char *xml_file;      /**< asset file name, e.g. "half_cheetah.xml" */
    int nq, nv, nu, nbody;     /**< expected model sizes (checked after loading) */
    uint32_t obs_dim;          /**< observation length */
    int frame_skip;            /**< mj_step calls per env step */
    double reset_noise_scale;  /**< qpos += U(-s, s); qvel += s*N(0,1) or U(-s, s) */
    bool qvel_noise_uniform;   /**< true: qvel noise is U(-s, s) (Humanoid); false: s*N(0,1) */
    bool has_termination;      /**< terminate_when_unhealthy */
    bool has_y;                /**< qpos[1] is a planar y coordinate (reported as info.y_position) */
    /** Tracked planar position (x, y) whose finite difference is the forward velocity. */
    void (*position)(const mjModel *m, const mjData *d, double xy[2]);
    /** Writes obs_dim values from the current data. */
    void (*observe)(const mjModel *m, const mjData *d, double *obs);
    /** Health predicate on the current data. */
    bool (*healthy)(const mjModel *m, const mjData *d);
    /** Reward from velocity, the applied action and the current data; fills the reward terms of info. */
    double (*reward)(const mjModel *m, const mjData *d, const double *action, double x_velocity,
                     bool healthy, gym_info *info);
} gym_task;

extern const gym_task gym_task_half_cheetah_v5;
extern const gym_task gym_task_ant_v5;
extern const gym_task gym_task_humanoid_v5;

/**
 * sum(clip(x, lo, hi)^2) summed in numpy's pairwise order (np.sum over a contiguous array), so
 * costs match gymnasium bit for bit. Pass -INFINITY/INFINITY for no clipping.
 */
double gym_sum_squares(const double *x, size_t n, double lo, double hi);

/** Looks a task up by Gymnasium id ("HalfCheetah-v5", "Ant-v5", "Humanoid-v5"); NULL if unknown. */
const gym_task *gym_task_by_name(const char *name);

/**
 * Creates an env for `task` from the MJCF file at `xml_path` and seeds its reset RNG.
 * The env must be reset before the first step. Returns NULL on failure and, if err != NULL,
 * writes a NUL-terminated message of at most err_len bytes.
 */
gym_env *gym_env_new(const gym_task *task, const char *xml_path, uint64_t seed, char *err, size_t err_len);

/**
 * Convenience: creates the env for the Gymnasium id `name` loading `<assets_dir>/<xml_file>`.
 */
gym_env *gym_env_new_by_name(const char *name, const char *assets_dir, uint64_t seed, char *err,
                             size_t err_len);

/** Frees an env (NULL is ignored). */
void gym_env_free(gym_env *env);

/** Message describing the last failure on this env ("" if none). Never NULL for a non-NULL env. */
const char *gym_env_last_error(const gym_env *env);

const gym_task *gym_env_task(const gym_env *env);
uint32_t gym_env_obs_dim(const gym_env *env);
uint32_t gym_env_act_dim(const gym_env *env);
int gym_env_nq(const gym_env *env);
int gym_env_nv(const gym_env *env);
/** Action bounds (actuator_ctrlrange), act_dim values each; valid while the env lives. */
const double *gym_env_act_low(const gym_env *env);
const double *gym_env_act_high(const gym_env *env);
/** Env step duration: timestep * frame_skip. */
double gym_env_dt(const gym_env *env);

/** Sets the TimeLimit (default 1000); 0 disables truncation. */
int gym_env_set_max_episode_steps(gym_env *env, uint64_t max_steps);

/**
 * Contact-margin compatibility for MuJoCo 2.2 (off by default: the XML's margins as loaded).
 * MuJoCo 2.2 combines the margins of a colliding geom pair as max(m1, m2); MuJoCo >= 2.3, which
 * gymnasium v5 requires, uses m1 + m2. With `on`, every geom margin is set to twice the XML
 * value when the linked library is older than 2.3, which reproduces the newer pair margin
 * whenever both geoms have the same margin (true for ant.xml and humanoid.xml). It is a no-op
 * on MuJoCo >= 2.3 and for HalfCheetah (no margins). Takes effect from the next mj_step.
 * Returns GYM_OK.
 */
int gym_env_set_margin_compat(gym_env *env, bool on);

/** Re-seeds the reset RNG (like gymnasium's reset(seed=...)); the next reset uses the new stream. */
void gym_env_seed(gym_env *env, uint64_t seed);

/** Starts an episode with fresh reset noise from the env's RNG; writes obs_dim values. */
int gym_env_reset(gym_env *env, double *obs_out);

/**
 * Starts an episode from the given post-noise state (what gymnasium's reset_model passes to
 * set_state): mj_resetData, copy qpos (nq) / qvel (nv), mj_forward, keep the given qpos.
 * obs_out (may be NULL) receives the reset observation.
 */
int gym_env_reset_to_state(gym_env *env, const double *qpos, const double *qvel, double *obs_out);

/**
 * One env step. action has act_dim entries (not clipped; non-finite entries are rejected with
 * GYM_ERR_NON_FINITE and the env is left unchanged). Any of the outputs may be NULL.
 * Stepping after terminated/truncated is allowed (as in gymnasium) and keeps counting steps.
 */
int gym_env_step(gym_env *env, const double *action, double *obs_out, double *reward_out,
                 bool *terminated_out, bool *truncated_out, gym_info *info_out);

/** Copies the full physics state (qpos: nq values, qvel: nv values); either may be NULL. */
int gym_env_get_state(const gym_env *env, double *qpos, double *qvel);

/**
 * gymnasium's MujocoEnv.set_state: copy qpos/qvel, mj_forward (keeping the given qpos), no
 * data reset and no change of the episode step count. obs_out may be NULL.
 */
int gym_env_set_state(gym_env *env, const double *qpos, const double *qvel, double *obs_out);

/** Info of the last step (zeros with is_healthy = true right after a reset). */
int gym_env_info(const gym_env *env, gym_info *out);

/** Direct access for diagnostics and tests. */
const mjModel *gym_env_model(const gym_env *env);
mjData *gym_env_data(gym_env *env);

/*
 * Adapter for the tfms3 C ABI (struct tfms3_env in tfms3.h). The two functions below have
 * exactly the signatures of tfms3_reset_fn / tfms3_step_fn, with `user` = the gym_env*:
 * reset re-seeds with `seed` and resets; step reports failures (e.g. non-finite action) as a
 * non-zero return. They return 0 on success.
 */
int gym_env_tfms3_reset(void *user, uint64_t seed, double *obs_out);
int gym_env_tfms3_step(void *user, const double *action, double *obs_out, double *reward_out,
                       bool *terminated_out, bool *truncated_out);

#ifdef __cplusplus
}
#endif

/*
 * Define GYM_ENV_WITH_TFMS3 before including this header to have tfms3.h included here and
 * get gym_env_as_tfms3(), which fills a tfms3_env for library-driven training.
 */
#if defined(GYM_ENV_WITH_TFMS3)
#include "tfms3.h"
/** Fills a tfms3_env whose callbacks drive `env` (env must outlive the struct's use). */
static inline tfms3_env gym_env_as_tfms3(gym_env *env) {
    tfms3_env e;
    e.user = env;
    e.obs_dim = gym_env_obs_dim(env);
    e.act_dim = gym_env_act_dim(env);
    e.act_low = gym_env_act_low(env);
    e.act_high = gym_env_act_high(env);
    e.reset = gym_env_tfms3_reset;
    e.step = gym_env_tfms3_step;
    return e;
}
#endif

#endif /* TFMS3_GYM_ENV_H */
