/*
 * plant.c: an environment (plant_env.h) as a self-resetting FMI 2.0 Co-Simulation FMU.
 *
 * Outputs the observation, the reward and the terminated/truncated flags (Booleans) of the
 * last step, and obs_seq, the sequence number of the observation (1 = the reset observation
 * published at initialization). One env step is taken per doStep when sync = false; with
 * sync = true (default) only when the controller's act_seq input equals obs_seq, i.e. when the
 * action answers the current observation (see fmu/README.md). The step after a flagged
 * observation resets the env (the action is ignored) and publishes the reset observation
 * with reward 0 and both flags 0.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmu_common.h"
#include "plant_env.h"

typedef struct plant {
    plant_env *env;
    int sync;
    int done_pending; /* the published observation ended an episode */
    double seq;
    double ep_return;
} plant;

static void publish(fmu_instance *c, plant *m, const double *obs, double reward, bool term, bool trunc) {
    for (int i = 0; i < FMU_OBS_DIM; i++) c->r[FMU_VR_OBS + i] = obs[i];
    c->r[FMU_VR_REWARD] = reward;
    c->i[FMU_VR_TERMINATED] = term ? 1 : 0; /* Booleans live in i[] */
    c->i[FMU_VR_TRUNCATED] = trunc ? 1 : 0;
    c->r[FMU_VR_OBS_SEQ] = m->seq;
}

static fmi2Status env_fail(fmu_instance *c, plant *m, const char *what) {
    fmu_log(c, fmi2Error, "%s failed: %s", what, plant_env_error(m->env));
    return fmi2Error;
}

fmi2Status model_init(fmu_instance *c) {
    model_free(c);
    plant *m = calloc(1, sizeof *m);
    if (!m) {
        fmu_log(c, fmi2Error, "out of memory");
        return fmi2Error;
    }
    c->model = m;
    m->sync = c->i[FMU_VR_SYNC] ? 1 : 0; /* Boolean */
    if (c->i[FMU_VR_SEED] < 0) {
        fmu_log(c, fmi2Error, "parameter 'seed' = %d: must be >= 0", c->i[FMU_VR_SEED]);
        return fmi2Error;
    }
    plant_params p = {c->resource_dir, "", (uint64_t)c->i[FMU_VR_SEED], 0};
#ifdef FMU_VR_MAX_EPISODE_STEPS
    if (c->i[FMU_VR_MAX_EPISODE_STEPS] < 0) {
        fmu_log(c, fmi2Error, "parameter 'max_episode_steps' = %d: must be >= 0", c->i[FMU_VR_MAX_EPISODE_STEPS]);
        return fmi2Error;
    }
    p.max_episode_steps = (uint64_t)c->i[FMU_VR_MAX_EPISODE_STEPS];
#endif
#ifdef FMU_VR_MODEL_PATH
    p.model_path = c->s[FMU_VR_MODEL_PATH] ? c->s[FMU_VR_MODEL_PATH] : "";
#endif
    char err[1024] = "";
    m->env = plant_env_new(&p, FMU_OBS_DIM, FMU_ACT_DIM, err, sizeof err);
    if (!m->env) {
        fmu_log(c, fmi2Error, "creating the environment failed: %s", err);
        return fmi2Error;
    }
    double obs[FMU_OBS_DIM];
    if (plant_env_reset(m->env, obs) != 0) return env_fail(c, m, "reset");
    m->seq = 1;
    publish(c, m, obs, 0.0, false, false);
    c->r[FMU_VR_EPISODE_RETURN] = 0;
    c->r[FMU_VR_EPISODES] = 0;
    return fmi2OK;
}

/* The initial outputs are the reset observation: the environment is built with the values set
 * so far, reset, published and freed again. Reset is deterministic in the seed, so
 * fmi2ExitInitializationMode publishes the same values (tests/fmu/test_hardening.py). */
fmi2Status model_initial_outputs(fmu_instance *c) {
    fmi2Status s = model_init(c);
    model_free(c);
    return s;
}

fmi2Status model_step(fmu_instance *c, double t, double h) {
    (void)t;
    (void)h;
    plant *m = (plant *)c->model;
    if (m->sync && c->r[FMU_VR_ACT_SEQ] != m->seq) return fmi2OK; /* wait for the answer to obs_seq */
    double obs[FMU_OBS_DIM], act[FMU_ACT_DIM], r = 0;
    bool te = false, tr = false;
    if (m->done_pending) {
        if (plant_env_reset(m->env, obs) != 0) return env_fail(c, m, "reset");
        m->done_pending = 0;
        m->ep_return = 0;
    } else {
        for (int j = 0; j < FMU_ACT_DIM; j++) {
            act[j] = c->r[FMU_VR_ACTION + j];
            if (!isfinite(act[j])) {
                fmu_log(c, fmi2Error, "action[%d] = %g is not finite", j, act[j]);
                return fmi2Error;
            }
        }
        if (plant_env_step(m->env, act, obs, &r, &te, &tr) != 0) return env_fail(c, m, "step");
        /* A finite action can still overflow the task's arithmetic (HalfCheetah's control cost
         * of an action of 1e300 is -inf): a non-finite output is an error, never published. */
        if (!isfinite(r)) {
            fmu_log(c, fmi2Error, "the step with this action gives a non-finite reward (%g): not published", r);
            return fmi2Error;
        }
        for (int i = 0; i < FMU_OBS_DIM; i++) {
            if (!isfinite(obs[i])) {
                fmu_log(c, fmi2Error, "the step with this action gives a non-finite observation[%d] (%g): not "
                        "published", i, obs[i]);
                return fmi2Error;
            }
        }
        m->ep_return += r;
        if (te || tr) {
            m->done_pending = 1;
            c->r[FMU_VR_EPISODES] += 1;
            c->r[FMU_VR_EPISODE_RETURN] = m->ep_return;
            fmu_log(c, fmi2OK, "episode %.0f ended (%s): return %g", c->r[FMU_VR_EPISODES],
                    te ? "terminated" : "truncated", m->ep_return);
        }
    }
    m->seq += 1;
    publish(c, m, obs, r, te, tr);
    return fmi2OK;
}

fmi2Status model_terminate(fmu_instance *c) {
    (void)c;
    return fmi2OK;
}

void model_free(fmu_instance *c) {
    plant *m = (plant *)c->model;
    if (!m) return;
    plant_env_free(m->env);
    free(m);
    c->model = NULL;
}

fmi2Status model_get_state(fmu_instance *c, unsigned char **buf, size_t *len) {
    (void)buf;
    (void)len;
    fmu_log(c, fmi2Error, "the plant FMUs do not support FMU states (canGetAndSetFMUstate=false)");
    return fmi2Error;
}

fmi2Status model_check_state(fmu_instance *c, fmu_phase phase, const unsigned char *buf, size_t len) {
    return model_set_state(c, phase, buf, len);
}

fmi2Status model_set_state(fmu_instance *c, fmu_phase phase, const unsigned char *buf, size_t len) {
    (void)phase;
    (void)buf;
    (void)len;
    fmu_log(c, fmi2Error, "the plant FMUs do not support FMU states (canGetAndSetFMUstate=false)");
    return fmi2Error;
}
