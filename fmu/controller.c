/*
 * controller.c: the tfms3 agent as an FMI 2.0 Co-Simulation FMU (TFMS3Controller).
 *
 * Each new observation (see fmu/README.md for the obs_seq / act_seq handshake) is one call:
 *  - training (mode = 0, until train_steps transitions): tfms3_step() with the protocol of
 *    tfms3.h: an episode's first observation is passed with reward 0 and no flags, each later
 *    one with the reward and the terminated/truncated flags of the transition that led to it;
 *    a flagged observation ends the episode (action output 0) and the next one starts a new
 *    episode (the plant's reset observation).
 *  - acting (mode = 1, or after the training budget): tfms3_act() (deterministic policy).
 * The agent is created (or loaded from `checkpoint`) in fmi2ExitInitializationMode, saved to
 * `save_path` in fmi2Terminate. FMU states snapshot the agent with tfms3_save/tfms3_load.
 */
#define _GNU_SOURCE /* dladdr: where this binary is (packaged_checkpoint); implies POSIX 2008 */
#include <dlfcn.h>
#include <errno.h>
#include <float.h>
#include <math.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "fmu_common.h"
#include "tfms3.h"

#define CKPT_RESOURCE "agent.tfms3"
/* Longest checkpoint / save path, with its NUL. */
#define CTRL_PATH_MAX 4096

typedef struct ctrl_state {
    /* Plain data: copied as is into FMU states. */
    int mode;           /* 0 train, 1 act */
    int sync;           /* 1 = handshake */
    int training;       /* currently calling tfms3_step */
    int episode_active; /* an episode is in progress */
    int warned_search;
    /* Where the stream is (tfms3_step_info of the last call). */
    uint32_t phase;
    uint64_t round;
    uint32_t candidate;
    int64_t train_steps;
    double last_seq;
    double ep_return;
    double last_return;
    double episodes;
    double seq_out; /* act_seq when sync = 0 */
} ctrl_state;

typedef struct ctrl {
    ctrl_state st;
    tfms3_agent *agent;
    char save_path[CTRL_PATH_MAX];
} ctrl;

static const char *str_param(fmu_instance *c, int vr) { return c->s[vr] ? c->s[vr] : ""; }

static fmi2Status lib_error(fmu_instance *c, const char *what, tfms3_status s) {
    fmu_log(c, fmi2Error, "%s failed: %s: %s", what, tfms3_status_name(s), tfms3_last_error_message());
    return fmi2Error;
}

static int file_exists(const char *path) {
    struct stat sb;
    return stat(path, &sb) == 0 && S_ISREG(sb.st_mode);
}

/* The checkpoint this FMU was packaged with, found from the binary's own location
 * (binaries/<platform>/X.so -> resources/agent.tfms3) rather than from fmuResourceLocation:
 * 1 (with its path in buf) if there is one. A host that passes a wrong resourceLocation
 * must get an error, not a fresh agent trained without a word. */
static int packaged_checkpoint(char *buf, size_t len) {
    Dl_info info;
    if (!dladdr((void *)&packaged_checkpoint, &info) || !info.dli_fname) return 0;
    char so[CTRL_PATH_MAX];
    if (snprintf(so, sizeof so, "%s", info.dli_fname) >= (int)sizeof so) return 0;
    for (int up = 0; up < 3; up++) { /* X.so, <platform>, binaries */
        char *slash = strrchr(so, '/');
        if (!slash) return 0;
        *slash = 0;
    }
    int n = snprintf(buf, len, "%s/resources/%s", so[0] ? so : "", CKPT_RESOURCE);
    return n > 0 && (size_t)n < len && file_exists(buf);
}

/* Applies one hyperparameter by name; logs the library's message on failure. */
static int set_key(fmu_instance *c, tfms3_config *cfg, const char *key, const char *value) {
    tfms3_status s = tfms3_config_set(cfg, key, value);
    if (s != TFMS3_OK) {
        fmu_log(c, fmi2Error, "parameter '%s' = '%s' rejected: %s", key, value, tfms3_last_error_message());
        return 0;
    }
    return 1;
}

/* Sets every hyperparameter parameter (and `config`'s entries) on `cfg`. */
static int build_config(fmu_instance *c, tfms3_config *cfg) {
    char buf[64];
    static const struct { const char *key; int vr; } strs[] = {
        {"variant", FMU_VR_VARIANT}, {"surrogate", FMU_VR_SURROGATE}, {"search_mode", FMU_VR_SEARCH_MODE}};
    for (size_t k = 0; k < sizeof strs / sizeof strs[0]; k++)
        if (!set_key(c, cfg, strs[k].key, str_param(c, strs[k].vr))) return 0;
    static const struct { const char *key; int vr; } ints[] = {
        {"seed", FMU_VR_SEED}, {"start_steps", FMU_VR_START_STEPS}, {"batch_size", FMU_VR_BATCH_SIZE},
        {"policy_delay", FMU_VR_POLICY_DELAY}, {"buffer_size", FMU_VR_BUFFER_SIZE},
        {"search_start", FMU_VR_SEARCH_START}, {"search_period", FMU_VR_SEARCH_PERIOD},
        {"subspace_rank", FMU_VR_SUBSPACE_RANK}, {"context_size", FMU_VR_CONTEXT_SIZE},
        {"inner_iters", FMU_VR_INNER_ITERS}, {"candidates", FMU_VR_CANDIDATES},
        {"episodes_per_candidate", FMU_VR_EPISODES_PER_CANDIDATE}, {"stream_window", FMU_VR_STREAM_WINDOW}};
    for (size_t k = 0; k < sizeof ints / sizeof ints[0]; k++) {
        snprintf(buf, sizeof buf, "%d", c->i[ints[k].vr]);
        if (!set_key(c, cfg, ints[k].key, buf)) return 0;
    }
    static const struct { const char *key; int vr; } reals[] = {
        {"gamma", FMU_VR_GAMMA}, {"tau", FMU_VR_TAU}, {"lr_actor", FMU_VR_LR_ACTOR},
        {"lr_critic", FMU_VR_LR_CRITIC}, {"policy_noise", FMU_VR_POLICY_NOISE},
        {"noise_clip", FMU_VR_NOISE_CLIP}, {"expl_noise", FMU_VR_EXPL_NOISE}};
    for (size_t k = 0; k < sizeof reals / sizeof reals[0]; k++) {
        snprintf(buf, sizeof buf, "%.17g", c->r[reals[k].vr]);
        if (!set_key(c, cfg, reals[k].key, buf)) return 0;
    }
    if (!set_key(c, cfg, "hidden_sizes", str_param(c, FMU_VR_HIDDEN_SIZES))) return 0;
    /* config = "key=value;key=value" */
    const char *extra = str_param(c, FMU_VR_CONFIG);
    char *copy = strdup(extra), *save = NULL;
    if (!copy) return 0;
    int ok = 1;
    for (char *tok = strtok_r(copy, ";", &save); tok && ok; tok = strtok_r(NULL, ";", &save)) {
        while (*tok == ' ') tok++;
        if (!*tok) continue;
        char *eq = strchr(tok, '=');
        if (!eq) {
            fmu_log(c, fmi2Error, "parameter 'config': entry '%s' is not key=value", tok);
            ok = 0;
            break;
        }
        *eq = 0;
        ok = set_key(c, cfg, tok, eq + 1);
    }
    free(copy);
    return ok;
}

/* Whether the agent takes FMU_OBS_DIM observations and gives FMU_ACT_DIM actions. */
static int check_dims(fmu_instance *c, tfms3_agent *a, const char *path) {
    uint32_t od = 0, ad = 0;
    tfms3_status s = tfms3_agent_dims(a, &od, &ad, NULL, NULL);
    if (s != TFMS3_OK) {
        fmu_log(c, fmi2Error, "checkpoint '%s': %s", path, tfms3_last_error_message());
        return 0;
    }
    if (od != FMU_OBS_DIM || ad != FMU_ACT_DIM) {
        fmu_log(c, fmi2Error, "checkpoint '%s' is for %u observations / %u actions, this FMU has %d / %d", path,
                (unsigned)od, (unsigned)ad, FMU_OBS_DIM, FMU_ACT_DIM);
        return 0;
    }
    double lo[FMU_ACT_DIM], hi[FMU_ACT_DIM];
    if (tfms3_agent_dims(a, NULL, NULL, lo, hi) != TFMS3_OK) return 0;
    for (int j = 0; j < FMU_ACT_DIM; j++) {
        if (lo[j] != FMU_ACT_LOW[j] || hi[j] != FMU_ACT_HIGH[j]) {
            fmu_log(c, fmi2Error,
                    "checkpoint '%s' has action bounds [%g, %g] for action[%d], this FMU [%g, %g]", path, lo[j],
                    hi[j], j, FMU_ACT_LOW[j], FMU_ACT_HIGH[j]);
            return 0;
        }
    }
    return 1;
}

static void write_outputs(fmu_instance *c, ctrl *m, const double *act, double seq) {
    for (int j = 0; j < FMU_ACT_DIM; j++) c->r[FMU_VR_ACTION + j] = act[j];
    c->r[FMU_VR_ACT_SEQ] = seq;
    c->i[FMU_VR_TRAINING] = m->st.training ? 1 : 0; /* Boolean */
    tfms3_stats stats;
    if (m->agent && tfms3_agent_stats(m->agent, &stats) == TFMS3_OK) c->r[FMU_VR_ENV_STEPS] = (double)stats.env_steps;
    c->r[FMU_VR_EPISODES] = m->st.episodes;
    c->r[FMU_VR_LAST_EPISODE_RETURN] = m->st.last_return;
    c->i[FMU_VR_SEARCH_PHASE] = m->st.phase == TFMS3_PHASE_CANDIDATE ? 1 : 0; /* Boolean */
    c->r[FMU_VR_SEARCH_ROUND] = (double)m->st.round;
    c->r[FMU_VR_SEARCH_CANDIDATE] = (double)m->st.candidate;
    if (m->agent && tfms3_agent_stats(m->agent, &stats) == TFMS3_OK) c->r[FMU_VR_SEARCH_ROUNDS] = (double)stats.search_rounds;
}

/* The controller's outputs describe its agent (actions, counters, a loaded checkpoint's steps),
 * which fmi2ExitInitializationMode creates; building an agent for every getter would load the
 * checkpoint twice. In initialization mode they read as before it (zero), as fmu/README.md says. */
fmi2Status model_initial_outputs(fmu_instance *c) {
    (void)c;
    return fmi2OK;
}

fmi2Status model_init(fmu_instance *c) {
    model_free(c);
    ctrl *m = calloc(1, sizeof *m);
    if (!m) {
        fmu_log(c, fmi2Error, "out of memory");
        return fmi2Error;
    }
    c->model = m;
    m->st.mode = c->i[FMU_VR_MODE];
    m->st.sync = c->i[FMU_VR_SYNC] ? 1 : 0; /* Boolean: fmi2SetBoolean stores 0 or 1 */
    m->st.train_steps = c->i[FMU_VR_TRAIN_STEPS];
    if (m->st.mode != 0 && m->st.mode != 1) {
        fmu_log(c, fmi2Error, "parameter 'mode' = %d: must be 0 (train) or 1 (act)", m->st.mode);
        return fmi2Error;
    }
    if (m->st.train_steps < 0) {
        fmu_log(c, fmi2Error, "parameter 'train_steps' = %lld: must be >= 0", (long long)m->st.train_steps);
        return fmi2Error;
    }
    if (c->i[FMU_VR_SEED] < 0) {
        fmu_log(c, fmi2Error, "parameter 'seed' = %d: must be >= 0", c->i[FMU_VR_SEED]);
        return fmi2Error;
    }
    const char *save = str_param(c, FMU_VR_SAVE_PATH);
    if (save[0] && save[0] != '/') {
        fmu_log(c, fmi2Error, "parameter 'save_path' = '%s': must be an absolute path (FMPy runs the FMU "
                "in a temporary folder)", save);
        return fmi2Error;
    }
    if (strlen(save) >= sizeof m->save_path) {
        fmu_log(c, fmi2Error, "parameter 'save_path' is too long");
        return fmi2Error;
    }
    strcpy(m->save_path, save);

    /* Checkpoint: absolute, relative to resources/, or the packaged resources/agent.tfms3. */
    const char *ck = str_param(c, FMU_VR_CHECKPOINT);
    char path[CTRL_PATH_MAX] = "";
    if (ck[0] == '/') {
        /* Never truncated: a shortened path would name another file, which would be loaded. */
        if (strlen(ck) >= sizeof path) {
            fmu_log(c, fmi2Error, "parameter 'checkpoint' has %zu bytes, more than the %d a path may have",
                    strlen(ck), CTRL_PATH_MAX - 1);
            return fmi2Error;
        }
        snprintf(path, sizeof path, "%s", ck);
    } else if (ck[0]) {
        if (fmu_resource_path(c, ck, path, sizeof path) != 0) {
            fmu_log(c, fmi2Error, "parameter 'checkpoint' = '%s' is relative, and the resource location is unknown "
                    "or the joined path is longer than %d bytes", ck, CTRL_PATH_MAX - 1);
            return fmi2Error;
        }
    } else if (fmu_resource_path(c, CKPT_RESOURCE, path, sizeof path) != 0 || !file_exists(path)) {
        char own[CTRL_PATH_MAX];
        if (packaged_checkpoint(own, sizeof own)) {
            fmu_log(c, fmi2Error, "this FMU is packaged with a checkpoint (%s), but the resource location '%s' "
                    "has no %s: a wrong fmuResourceLocation? (set 'checkpoint' to load another agent)", own,
                    c->resource_dir, CKPT_RESOURCE);
            return fmi2Error;
        }
        path[0] = 0;
    }
    if (path[0]) {
        struct stat sb;
        if (stat(path, &sb) != 0) {
            if (errno == ENOENT)
                fmu_log(c, fmi2Error, "checkpoint file not found: '%s'", path);
            else
                fmu_log(c, fmi2Error, "checkpoint '%s' cannot be opened: %s", path, strerror(errno));
            return fmi2Error;
        }
        if (!S_ISREG(sb.st_mode)) {
            fmu_log(c, fmi2Error, "checkpoint '%s' is not a regular file (a FIFO, device or directory is never loaded)",
                    path);
            return fmi2Error;
        }
        tfms3_status s = tfms3_load(path, &m->agent);
        if (s != TFMS3_OK) {
            m->agent = NULL;
            return lib_error(c, "loading the checkpoint", s);
        }
        if (!check_dims(c, m->agent, path)) return fmi2Error;
        fmu_log(c, fmi2OK, "loaded agent from '%s' (its hyperparameters are used; the FMU's are ignored)", path);
    } else {
        tfms3_config *cfg = NULL;
        tfms3_status s = tfms3_config_new(&cfg);
        if (s != TFMS3_OK) return lib_error(c, "creating the configuration", s);
        if (!build_config(c, cfg)) {
            tfms3_config_free(cfg);
            return fmi2Error;
        }
        s = tfms3_agent_new(cfg, FMU_OBS_DIM, FMU_ACT_DIM, FMU_ACT_LOW, FMU_ACT_HIGH, &m->agent);
        tfms3_config_free(cfg);
        if (s != TFMS3_OK) {
            m->agent = NULL;
            return lib_error(c, "creating the agent", s);
        }
        if (m->st.mode == 1)
            fmu_log(c, fmi2Warning, "mode = act without a checkpoint: acting with an untrained policy");
    }
    const char *slog = str_param(c, FMU_VR_SEARCH_LOG);
    if (slog[0] && slog[0] != '/') {
        fmu_log(c, fmi2Error, "parameter 'search_log' = '%s': must be an absolute path (FMPy runs the FMU "
                "in a temporary folder)", slog);
        return fmi2Error;
    }
    if (slog[0]) {
        tfms3_status s = tfms3_search_log_path(m->agent, slog);
        if (s != TFMS3_OK) return lib_error(c, "setting the search log", s);
    }
    m->st.training = m->st.mode == 0;
    double zero[FMU_ACT_DIM] = {0};
    write_outputs(c, m, zero, 0.0);
    return fmi2OK;
}

fmi2Status model_step(fmu_instance *c, double t, double h) {
    (void)t;
    (void)h;
    ctrl *m = (ctrl *)c->model;
    if (!m || !m->agent) { /* cannot happen through a validated state; never a NULL dereference */
        fmu_log(c, fmi2Error, "fmi2DoStep: the controller has no agent (not initialized)");
        return fmi2Error;
    }
    double seq = c->r[FMU_VR_OBS_SEQ];
    if (m->st.sync) {
        if (!isfinite(seq)) {
            /* NaN never equals the last sequence number: every doStep would count as new. */
            fmu_log(c, fmi2Error, "input 'obs_seq' = %g is not finite", seq);
            return fmi2Error;
        }
        if (seq == 0.0 || seq == m->st.last_seq) return fmi2OK; /* no new observation: hold */
        m->st.last_seq = seq;
    } else {
        seq = ++m->st.seq_out;
    }
    double obs[FMU_OBS_DIM], act[FMU_ACT_DIM] = {0};
    for (int i = 0; i < FMU_OBS_DIM; i++) obs[i] = c->r[FMU_VR_OBS + i];
    double reward = c->r[FMU_VR_REWARD];
    bool term = c->i[FMU_VR_TERMINATED] != 0, trunc = c->i[FMU_VR_TRUNCATED] != 0; /* Booleans */
    if (m->st.training) {
        tfms3_step_info info;
        tfms3_status s;
        if (!m->st.episode_active) {
            s = tfms3_step(m->agent, obs, FMU_OBS_DIM, 0.0, false, false, act, FMU_ACT_DIM, &info);
            if (s != TFMS3_OK) return lib_error(c, "tfms3_step (episode start)", s);
            m->st.episode_active = 1;
            m->st.ep_return = 0;
        } else {
            /* The episode that this transition belongs to: a search candidate's or training. */
            uint32_t phase = m->st.phase, cand = m->st.candidate;
            uint64_t round = m->st.round;
            s = tfms3_step(m->agent, obs, FMU_OBS_DIM, reward, term, trunc, act, FMU_ACT_DIM, &info);
            if (s != TFMS3_OK) return lib_error(c, "tfms3_step", s);
            m->st.ep_return += reward;
            if (info.episode_done) {
                m->st.episode_active = 0;
                m->st.episodes += 1;
                m->st.last_return = m->st.ep_return;
                if (phase == TFMS3_PHASE_CANDIDATE)
                    fmu_log(c, fmi2OK, "search round %llu, candidate %u: episode return %g",
                            (unsigned long long)round, cand, m->st.ep_return);
                else
                    fmu_log(c, fmi2OK, "training episode %.0f: return %g, %llu transitions so far", m->st.episodes,
                            m->st.ep_return, (unsigned long long)info.env_steps);
                if (m->st.train_steps > 0 && info.env_steps >= (uint64_t)m->st.train_steps) {
                    m->st.training = 0;
                    fmu_log(c, fmi2OK, "training budget of %lld steps reached: acting from now on",
                            (long long)m->st.train_steps);
                }
            }
        }
        m->st.phase = info.phase;
        m->st.round = info.round;
        m->st.candidate = info.candidate;
        if (info.search_due && !m->st.warned_search && m->st.phase != TFMS3_PHASE_CANDIDATE) {
            /* Stream mode starts the round itself at the end of the episode; only rollout mode
             * (set through `config`) needs an environment the FMU does not own. */
            char mode[16] = "";
            tfms3_config *cfg = NULL;
            if (tfms3_agent_config(m->agent, &cfg) == TFMS3_OK) tfms3_config_get(cfg, "search_mode", mode, sizeof mode);
            tfms3_config_free(cfg);
            if (strcmp(mode, "stream") != 0) {
                m->st.warned_search = 1;
                fmu_log(c, fmi2Warning, "a search round is due, but search_mode = rollout needs a second environment "
                        "the FMU does not own: it is skipped (set search_mode = stream)");
            }
        }
    } else {
        /* Act mode sums the rewards itself (tfms3_step checks them in train mode): the same rule,
         * finite as a 32-bit float, so that the episode return cannot become NaN. */
        if (m->st.episode_active && !(isfinite(reward) && fabs(reward) <= FLT_MAX)) {
            fmu_log(c, fmi2Error, "input 'reward' = %g is not finite (as a 32-bit float, |x| <= 3.4e38)", reward);
            return fmi2Error;
        }
        if (!m->st.episode_active) {
            m->st.episode_active = 1;
            m->st.ep_return = 0;
        } else {
            m->st.ep_return += reward;
            if (term || trunc) {
                m->st.episode_active = 0;
                m->st.episodes += 1;
                m->st.last_return = m->st.ep_return;
                fmu_log(c, fmi2OK, "episode %.0f (acting): return %g", m->st.episodes, m->st.ep_return);
            }
        }
        if (m->st.episode_active) {
            tfms3_status s = tfms3_act(m->agent, obs, FMU_OBS_DIM, act, FMU_ACT_DIM);
            if (s != TFMS3_OK) return lib_error(c, "tfms3_act", s);
        }
    }
    write_outputs(c, m, act, seq);
    return fmi2OK;
}

fmi2Status model_terminate(fmu_instance *c) {
    ctrl *m = (ctrl *)c->model;
    if (!m || !m->agent || !m->save_path[0]) return fmi2OK;
    tfms3_status s = tfms3_save(m->agent, m->save_path);
    if (s != TFMS3_OK) return lib_error(c, "saving the agent", s);
    fmu_log(c, fmi2OK, "saved the agent to '%s'", m->save_path);
    return fmi2OK;
}

void model_free(fmu_instance *c) {
    ctrl *m = (ctrl *)c->model;
    if (!m) return;
    tfms3_agent_free(m->agent);
    free(m);
    c->model = NULL;
}

/* ---- FMU state: [ctrl_state][agent checkpoint bytes] ----------------------------------- */

static int make_tmp(char *dir, size_t dlen, char *file, size_t flen) {
    const char *base = getenv("TMPDIR");
    snprintf(dir, dlen, "%s/tfms3fmu.XXXXXX", base && base[0] ? base : "/tmp");
    if (!mkdtemp(dir)) return -1;
    snprintf(file, flen, "%s/state.tfms3", dir);
    return 0;
}

fmi2Status model_get_state(fmu_instance *c, unsigned char **buf, size_t *len) {
    ctrl *m = (ctrl *)c->model;
    size_t hdr = sizeof(uint8_t) + sizeof(ctrl_state);
    if (!m || !m->agent) { /* before initialization: no agent yet */
        *buf = calloc(1, hdr);
        if (!*buf) return fmi2Error;
        *len = hdr;
        return fmi2OK;
    }
    char dir[512], file[600];
    if (make_tmp(dir, sizeof dir, file, sizeof file) != 0) {
        fmu_log(c, fmi2Error, "fmi2GetFMUstate: cannot create a temporary folder");
        return fmi2Error;
    }
    fmi2Status ret = fmi2Error;
    tfms3_status s = tfms3_save(m->agent, file);
    if (s != TFMS3_OK) {
        lib_error(c, "fmi2GetFMUstate: tfms3_save", s);
    } else {
        FILE *f = fopen(file, "rb");
        long n = -1;
        if (f && fseek(f, 0, SEEK_END) == 0) n = ftell(f);
        unsigned char *b = n >= 0 ? malloc(hdr + (size_t)n) : NULL;
        if (f && b && fseek(f, 0, SEEK_SET) == 0 && fread(b + hdr, 1, (size_t)n, f) == (size_t)n) {
            b[0] = 1;
            memcpy(b + 1, &m->st, sizeof m->st);
            *buf = b;
            *len = hdr + (size_t)n;
            ret = fmi2OK;
        } else {
            free(b);
            fmu_log(c, fmi2Error, "fmi2GetFMUstate: cannot read back the agent snapshot");
        }
        if (f) fclose(f);
    }
    unlink(file);
    rmdir(dir);
    return ret;
}

/* The controller part of a state: the flag (1 = an agent follows), ctrl_state, and then the
 * agent's checkpoint bytes. Checked field by field, and against the instance phase the state
 * restores: an agent exists exactly in step mode and after fmi2Terminate (a state taken before
 * initialization holds none, and one that claims step mode without an agent would make the next
 * fmi2DoStep dereference NULL); a state of the error state may hold one or not (a failed step
 * keeps its agent, a failed initialization has none), and nothing steps from there. */
static int check_ctrl_header(fmu_instance *c, fmu_phase phase, const unsigned char *buf, size_t len,
                             ctrl_state *st) {
    size_t hdr = sizeof(uint8_t) + sizeof(ctrl_state);
    const char *bad = NULL;
    int has_agent = buf && len >= 1 ? buf[0] : -1;
    if (!buf || len < hdr || buf[0] > 1) bad = "truncated, or its agent flag is neither 0 nor 1";
    else if (phase != FMU_ST_ERROR && has_agent != (phase == FMU_ST_STEP || phase == FMU_ST_TERMINATED))
        bad = has_agent ? "it holds an agent but restores a phase before initialization"
                        : "it restores step mode (or terminated) but holds no agent";
    else if (!has_agent && len != hdr) bad = "it holds no agent but has trailing bytes";
    else if (has_agent && len < hdr + 24) bad = "its agent snapshot is truncated";
    if (!bad) {
        memcpy(st, buf + 1, sizeof *st);
        int flags_ok = (st->mode == 0 || st->mode == 1) && (st->sync == 0 || st->sync == 1) &&
                       (st->training == 0 || st->training == 1) && (st->episode_active == 0 || st->episode_active == 1) &&
                       (st->warned_search == 0 || st->warned_search == 1);
        if (!flags_ok) bad = "a flag (mode, sync, training, episode, warning) is neither 0 nor 1";
        else if (st->training && st->mode != 0) bad = "it trains in act mode";
        else if (st->phase != TFMS3_PHASE_TRAINING && st->phase != TFMS3_PHASE_CANDIDATE) bad = "unknown stream phase";
        else if (st->phase == TFMS3_PHASE_CANDIDATE && st->round == 0) bad = "a candidate phase outside a round";
        else if (st->train_steps < 0) bad = "negative train_steps";
        else if (!isfinite(st->last_seq) || !isfinite(st->ep_return) || !isfinite(st->last_return) ||
                 !isfinite(st->seq_out))
            bad = "a non-finite sequence number or return";
        else if (!(st->episodes >= 0 && st->episodes <= 9007199254740992.0 && floor(st->episodes) == st->episodes))
            bad = "the episode count is not a non-negative integer";
    }
    if (bad) {
        fmu_log(c, fmi2Error, "corrupt controller state: %s", bad);
        return 0;
    }
    return 1;
}

/* The agent of a state (its checkpoint bytes, validated by tfms3_load like any checkpoint and
 * checked against this FMU's sizes and bounds); NULL after logging why. */
static tfms3_agent *load_state_agent(fmu_instance *c, const char *fn, const unsigned char *bytes, size_t n) {
    char dir[512], file[600];
    if (make_tmp(dir, sizeof dir, file, sizeof file) != 0) {
        fmu_log(c, fmi2Error, "%s: cannot create a temporary folder", fn);
        return NULL;
    }
    FILE *f = fopen(file, "wb");
    int ok = f && fwrite(bytes, 1, n, f) == n;
    if (f && fclose(f) != 0) ok = 0;
    tfms3_agent *a = NULL;
    if (!ok) {
        fmu_log(c, fmi2Error, "%s: cannot write the agent snapshot", fn);
    } else {
        tfms3_status s = tfms3_load(file, &a);
        if (s != TFMS3_OK) {
            char what[128];
            snprintf(what, sizeof what, "%s: the state's agent (tfms3_load)", fn);
            lib_error(c, what, s);
            a = NULL;
        } else if (!check_dims(c, a, "in the FMU state")) {
            tfms3_agent_free(a);
            a = NULL;
        }
    }
    unlink(file);
    rmdir(dir);
    return a;
}

fmi2Status model_check_state(fmu_instance *c, fmu_phase phase, const unsigned char *buf, size_t len) {
    ctrl_state st;
    if (!check_ctrl_header(c, phase, buf, len, &st)) return fmi2Error;
    if (buf[0] == 0) return fmi2OK;
    size_t hdr = sizeof(uint8_t) + sizeof(ctrl_state);
    tfms3_agent *a = load_state_agent(c, "fmi2DeSerializeFMUstate", buf + hdr, len - hdr);
    if (!a) return fmi2Error;
    tfms3_agent_free(a);
    return fmi2OK;
}

fmi2Status model_set_state(fmu_instance *c, fmu_phase phase, const unsigned char *buf, size_t len) {
    ctrl_state st;
    if (!check_ctrl_header(c, phase, buf, len, &st)) return fmi2Error;
    if (buf[0] == 0) { /* a state taken before initialization */
        model_free(c);
        return fmi2OK;
    }
    size_t hdr = sizeof(uint8_t) + sizeof(ctrl_state);
    tfms3_agent *a = load_state_agent(c, "fmi2SetFMUstate", buf + hdr, len - hdr);
    if (!a) return fmi2Error;
    /* A checkpoint holds no log path: the instance's search_log goes on with the restored agent. */
    const char *slog = str_param(c, FMU_VR_SEARCH_LOG);
    if (slog[0] == '/') {
        tfms3_status s = tfms3_search_log_path(a, slog);
        if (s != TFMS3_OK) {
            tfms3_agent_free(a);
            return lib_error(c, "fmi2SetFMUstate: the search log", s);
        }
    }
    ctrl *m = (ctrl *)c->model;
    if (!m) {
        m = calloc(1, sizeof *m);
        if (!m) {
            tfms3_agent_free(a);
            fmu_log(c, fmi2Error, "fmi2SetFMUstate: out of memory");
            return fmi2Error;
        }
        c->model = m;
    }
    tfms3_agent_free(m->agent);
    m->agent = a;
    m->st = st;
    snprintf(m->save_path, sizeof m->save_path, "%s", str_param(c, FMU_VR_SAVE_PATH));
    return fmi2OK;
}
