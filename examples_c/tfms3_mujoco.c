/*
 * tfms3_mujoco.c - trains a tfms3 agent (TD3 or TFM-S3) on a Gymnasium v5 MuJoCo task through
 * the tfms3 C ABI (include/tfms3.h) and the C hosts in envs/.
 *
 * usage: tfms3-mujoco --env HalfCheetah-v5 --variant td3 --steps N --seed S --out DIR
 *                     [--eval-every E] [--eval-episodes 10] [--set key=value]... [--resume | --force]
 *                     [--assets DIR] [--checkpoint-every C] [--quiet]   (--help lists them all)
 *
 * DIR receives
 *   config.json      run arguments + the agent configuration (tfms3_config_to_json)
 *   progress.csv     env_step,episode,return,length,wall_s  (one row per finished training episode)
 *   eval.csv         env_step,eval_mean,eval_std,total_env_steps  (total includes search rollouts)
 *   checkpoint.tfms3 full training state (tfms3_save, atomic), written at the first episode end
 *                    after every C training steps, on SIGINT/SIGTERM and at the end
 *   search.jsonl     one line per search round (tfms3 variants)
 * An existing non-empty DIR is refused unless --resume or --force is given (--force starts the
 * run over in DIR: an earlier checkpoint.tfms3 and search.jsonl are removed, so that neither a
 * later --resume nor the rounds' log can mix in the earlier run; other files are rewritten).
 * --resume loads DIR/checkpoint.tfms3 and continues to N steps; CSV rows and search.jsonl
 * records written after that checkpoint (by a killed run) are dropped so that nothing is
 * counted twice. Checkpoints are
 * taken between episodes, so a resumed run starts a fresh episode with a fresh env.
 * --margin-compat on (default) doubles the geom margins when linked against MuJoCo < 2.3, so
 * that contacts behave as in the MuJoCo >= 2.3 that gymnasium v5 uses (gym_env.h).
 * Evaluation runs the deterministic policy on a separate env instance, episodes seeded
 * seed+100, seed+101, ... (tfms3_evaluate), at step 0 and every E training steps.
 */
#ifndef _POSIX_C_SOURCE
#define _POSIX_C_SOURCE 200809L
#endif
#define GYM_ENV_WITH_TFMS3
#include "gym_env.h"

#include <dirent.h>
#include <errno.h>
#include <getopt.h>
#include <inttypes.h>
#include <math.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#define MAX_SETS 64
#define MAX_SEARCH_ENVS 64

typedef struct args {
    const char *env_name, *variant, *surrogate, *device, *out, *assets;
    uint64_t steps, seed, eval_every, checkpoint_every;
    uint32_t eval_episodes;
    uint32_t search_envs; /* env instances for the search rollouts; 0: one per online CPU */
    const char *sets[MAX_SETS];
    int n_sets;
    bool resume, force, quiet;
    bool margin_compat; /* gym_env_set_margin_compat (only acts on MuJoCo < 2.3) */
} args;

/* State shared with the episode callback. */
typedef struct run {
    FILE *progress;
    double wall0;       /* monotonic time at start of this process */
    double wall_offset; /* wall seconds already spent by earlier (resumed) processes */
    uint64_t episodes;
    double last_return;
    double last_eval;
    bool have_eval;
    bool checkpoint_due;  /* stop at the next episode end to checkpoint */
    uint64_t next_checkpoint;
    uint64_t target_steps, start_steps;
    double last_print;
    bool tty, quiet;
} run;

static volatile sig_atomic_t g_stop;

static void on_signal(int sig) {
    (void)sig;
    g_stop = 1;
}

static double now_s(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static void usage(FILE *f) {
    fprintf(f,
            "usage: tfms3-mujoco --env ENV --steps N --seed S --out DIR [options]\n"
            "\n"
            "Trains a tfms3 agent on a Gymnasium v5 MuJoCo task and writes config.json, progress.csv,\n"
            "eval.csv, search.jsonl and checkpoint.tfms3 in DIR.\n"
            "\n"
            "required:\n"
            "  --env ENV               task: HalfCheetah-v5, Ant-v5 or Humanoid-v5\n"
            "  --steps N               training env steps to reach (with --resume: the total)\n"
            "  --seed S                seed of the agent and the training env; eval episodes use S+100, S+101, ...\n"
            "  --out DIR               run folder, created if missing; an existing non-empty one is refused\n"
            "                          unless --resume or --force is given\n"
            "options:\n"
            "  --variant V             td3, tfms3, oneshot or random (default: td3)\n"
            "  --surrogate S           tabpfn, pfn or gp (default: the library's, tabpfn)\n"
            "  --device D              TabPFN device: cpu, cuda or cuda:N (default: the library's, cpu)\n"
            "  --set KEY=VALUE         a configuration key (see the README); repeatable, at most %d\n"
            "  --eval-every E          evaluate at step 0 and every E training steps; 0: never (default: 10000)\n"
            "  --eval-episodes K       deterministic episodes per evaluation, 1..100000 (default: 10)\n"
            "  --search-envs N         env instances the search rounds roll out on at once, one library thread\n"
            "                          each, 1..%d; the run is bit-identical whatever N (default: one per\n"
            "                          online CPU)\n"
            "  --checkpoint-every C    checkpoint at the first episode end after every C steps; 0: only on\n"
            "                          SIGINT/SIGTERM and at the end (default: 50000)\n"
            "  --resume                continue from DIR/checkpoint.tfms3 (CSV rows and search.jsonl rounds\n"
            "                          after it are dropped; --set is ignored); without a checkpoint, start\n"
            "                          fresh in DIR\n"
            "  --force                 start over in an existing non-empty DIR: its checkpoint.tfms3 and\n"
            "                          search.jsonl are removed, config.json and the CSVs rewritten\n"
            "  --assets DIR            folder of gymnasium's MuJoCo XMLs (default: $TFMS3_ASSETS, else build/assets)\n"
            "  --margin-compat on|off  double the geom margins on MuJoCo < 2.3, as gymnasium v5 sees them\n"
            "                          (default: on)\n"
            "  --quiet                 no progress lines\n"
            "  -h, --help              this text, then exit\n"
            "  --version               the tfms3 and MuJoCo versions, then exit\n"
            "\n"
            "environment:\n"
            "  TFMS3_ASSETS            default of --assets\n"
            "  TFMS3_TABPFN_MODEL      tabpfn-v2-regressor.ckpt for --surrogate tabpfn when the key tabpfn_model\n"
            "                          is empty; else the official cache ($TABPFN_MODEL_CACHE_DIR,\n"
            "                          $XDG_CACHE_HOME/tabpfn or ~/.cache/tabpfn); else the shipped PFN\n"
            "\n"
            "exit status: 0 done, 1 a run-time failure, 2 bad arguments or a refused --out, 130 interrupted\n"
            "(SIGINT/SIGTERM; the checkpoint is written, continue with --resume)\n",
            MAX_SETS, MAX_SEARCH_ENVS);
}

static void print_version(void) {
    char header[64];
    snprintf(header, sizeof header, "%d.%d.%d", TFMS3_VERSION_MAJOR, TFMS3_VERSION_MINOR, TFMS3_VERSION_PATCH);
    printf("tfms3-mujoco %s\n", tfms3_version());
    /* A host linked against another library than its header describes is worth a bug report. */
    printf("tfms3 library %s (header %s%s)\n", tfms3_version(), header,
           strcmp(header, tfms3_version()) ? ", which differs" : "");
    printf("MuJoCo %s (mj_version %d, header %d)\n", mj_versionString(), mj_version(), mjVERSION_HEADER);
}

/* Every parse error is one line, so that scripts and the experiments driver's log tail show it whole. */
static int arg_error(const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    fputs("tfms3-mujoco: ", stderr);
    vfprintf(stderr, fmt, ap);
    fputs(" (see --help)\n", stderr);
    va_end(ap);
    return -1;
}

static int parse_u64(const char *s, uint64_t *out) {
    if (!s || !*s || *s == '-') return -1;
    char *end;
    errno = 0;
    unsigned long long v = strtoull(s, &end, 10);
    if (errno || *end) return -1;
    *out = (uint64_t)v;
    return 0;
}

/* getopt_long values of the options without a short form. */
enum {
    OPT_ENV = 256,
    OPT_VARIANT,
    OPT_SURROGATE,
    OPT_DEVICE,
    OPT_OUT,
    OPT_ASSETS,
    OPT_STEPS,
    OPT_SEED,
    OPT_EVAL_EVERY,
    OPT_CHECKPOINT_EVERY,
    OPT_EVAL_EPISODES,
    OPT_SEARCH_ENVS,
    OPT_SET,
    OPT_MARGIN_COMPAT,
    OPT_RESUME,
    OPT_FORCE,
    OPT_QUIET,
    OPT_VERSION,
};

static const struct option long_options[] = {
    {"env", required_argument, NULL, OPT_ENV},
    {"variant", required_argument, NULL, OPT_VARIANT},
    {"surrogate", required_argument, NULL, OPT_SURROGATE},
    {"device", required_argument, NULL, OPT_DEVICE},
    {"out", required_argument, NULL, OPT_OUT},
    {"assets", required_argument, NULL, OPT_ASSETS},
    {"steps", required_argument, NULL, OPT_STEPS},
    {"seed", required_argument, NULL, OPT_SEED},
    {"eval-every", required_argument, NULL, OPT_EVAL_EVERY},
    {"checkpoint-every", required_argument, NULL, OPT_CHECKPOINT_EVERY},
    {"eval-episodes", required_argument, NULL, OPT_EVAL_EPISODES},
    {"search-envs", required_argument, NULL, OPT_SEARCH_ENVS},
    {"set", required_argument, NULL, OPT_SET},
    {"margin-compat", required_argument, NULL, OPT_MARGIN_COMPAT},
    {"resume", no_argument, NULL, OPT_RESUME},
    {"force", no_argument, NULL, OPT_FORCE},
    {"quiet", no_argument, NULL, OPT_QUIET},
    {"help", no_argument, NULL, 'h'},
    {"version", no_argument, NULL, OPT_VERSION},
    {NULL, 0, NULL, 0},
};

static const char *option_name(int val) {
    for (const struct option *o = long_options; o->name; o++)
        if (o->val == val) return o->name;
    return "?";
}

/* How many long options start with the name in `arg` ("--eval" or "--eval=3" -> 2): getopt_long
 * reports unknown and ambiguous abbreviations alike. */
static int prefix_matches(const char *arg) {
    if (strncmp(arg, "--", 2) != 0) return 0;
    arg += 2;
    size_t n = strcspn(arg, "=");
    int k = 0;
    for (const struct option *o = long_options; o->name; o++) k += strncmp(o->name, arg, n) == 0;
    return k;
}

static int parse_args(int argc, char **argv, args *a) {
    memset(a, 0, sizeof *a);
    a->variant = "td3";
    a->assets = getenv("TFMS3_ASSETS") ? getenv("TFMS3_ASSETS") : "build/assets";
    a->eval_episodes = 10;
    a->eval_every = 10000;
    a->checkpoint_every = 50000;
    a->margin_compat = true;
    bool have_steps = false, have_seed = false;
    /* Our own messages instead of getopt's, which would not name --help. */
    opterr = 0;
    int c;
    while ((c = getopt_long(argc, argv, ":h", long_options, NULL)) != -1) {
        const char *v = optarg;
        uint64_t u = 0;
        bool is_u64 = c == OPT_STEPS || c == OPT_SEED || c == OPT_EVAL_EVERY || c == OPT_CHECKPOINT_EVERY ||
                      c == OPT_EVAL_EPISODES || c == OPT_SEARCH_ENVS;
        if (is_u64 && parse_u64(v, &u))
            return arg_error("--%s: '%s' is not a non-negative integer", option_name(c), v);
        switch (c) {
        case OPT_ENV: a->env_name = v; break;
        case OPT_VARIANT: a->variant = v; break;
        case OPT_SURROGATE: a->surrogate = v; break;
        case OPT_DEVICE: a->device = v; break;
        case OPT_OUT: a->out = v; break;
        case OPT_ASSETS: a->assets = v; break;
        case OPT_STEPS: a->steps = u; have_steps = true; break;
        case OPT_SEED: a->seed = u; have_seed = true; break;
        case OPT_EVAL_EVERY: a->eval_every = u; break;
        case OPT_CHECKPOINT_EVERY: a->checkpoint_every = u; break;
        case OPT_EVAL_EPISODES:
            if (u == 0 || u > 100000) return arg_error("--eval-episodes must be in 1..100000");
            a->eval_episodes = (uint32_t)u;
            break;
        case OPT_SEARCH_ENVS:
            if (u == 0 || u > MAX_SEARCH_ENVS) return arg_error("--search-envs must be in 1..%d", MAX_SEARCH_ENVS);
            a->search_envs = (uint32_t)u;
            break;
        case OPT_SET:
            if (!strchr(v, '=') || v[0] == '=') return arg_error("--set expects key=value, got '%s'", v);
            if (a->n_sets == MAX_SETS) return arg_error("at most %d --set options", MAX_SETS);
            a->sets[a->n_sets++] = v;
            break;
        case OPT_MARGIN_COMPAT:
            if (!strcmp(v, "on")) a->margin_compat = true;
            else if (!strcmp(v, "off")) a->margin_compat = false;
            else return arg_error("--margin-compat expects on or off, got '%s'", v);
            break;
        case OPT_RESUME: a->resume = true; break;
        case OPT_FORCE: a->force = true; break;
        case OPT_QUIET: a->quiet = true; break;
        case 'h': usage(stdout); exit(0);
        case OPT_VERSION: print_version(); exit(0);
        case ':': return arg_error("%s needs a value", argv[optind - 1]);
        default: /* '?': unknown or ambiguous, or a value given to a flag (--quiet=1) */
            if (optopt >= OPT_ENV || (optopt == 'h' && !strncmp(argv[optind - 1], "--", 2)))
                return arg_error("'%s' takes no value", argv[optind - 1]);
            if (optopt) return arg_error("unknown option '-%c'", optopt);
            if (prefix_matches(argv[optind - 1]) > 1)
                return arg_error("ambiguous option '%s'", argv[optind - 1]);
            return arg_error("unknown option '%s'", argv[optind - 1]);
        }
    }
    if (optind < argc) return arg_error("unexpected argument '%s'", argv[optind]);
    if (!a->env_name || !a->out || !have_steps || !have_seed)
        return arg_error("--env, --steps, --seed and --out are required");
    if (a->seed > UINT64_MAX - 100000) return arg_error("--seed too large");
    return 0;
}

static int fail_tfms3(const char *what, tfms3_status st) {
    fprintf(stderr, "tfms3-mujoco: %s failed (status %d): %s\n", what, (int)st, tfms3_last_error_message());
    return 1;
}

static int path_join(char *buf, size_t len, const char *dir, const char *name) {
    int n = snprintf(buf, len, "%s/%s", dir, name);
    return (n < 0 || (size_t)n >= len) ? -1 : 0;
}

/* The atomic rewrite of a log file shared by the two truncations below: `path` opened for
 * reading and `tmp` (path + ".tmp") for writing. Returns 1 when both are open, 0 when there
 * is no file to rewrite, -1 on an error. */
static int rewrite_begin(const char *path, char tmp[4200], FILE **in, FILE **out) {
    *in = fopen(path, "r");
    if (!*in) return 0;
    if (snprintf(tmp, 4200, "%s.tmp", path) >= 4200 || !(*out = fopen(tmp, "w"))) {
        fclose(*in);
        return -1;
    }
    return 1;
}

/* Closes both files and moves `tmp` over `path`; -1 if anything failed. */
static int rewrite_end(const char *path, const char *tmp, FILE *in, FILE *out) {
    fclose(in);
    int bad = ferror(out);
    bad |= fclose(out);
    return (bad || rename(tmp, path) != 0) ? -1 : 0;
}

/* Keeps the header and the rows whose first field (env_step) is <= max_step; atomic rewrite. */
static int truncate_csv(const char *path, uint64_t max_step, double *last_wall, uint64_t *rows_kept) {
    char tmp[4200];
    FILE *in, *out;
    int opened = rewrite_begin(path, tmp, &in, &out);
    if (opened <= 0) return opened; /* 0: nothing to truncate */
    char *line = NULL;
    size_t cap = 0;
    bool header = true;
    uint64_t kept = 0;
    while (getline(&line, &cap, in) > 0) {
        if (header) {
            fputs(line, out);
            header = false;
            continue;
        }
        char *end;
        unsigned long long step = strtoull(line, &end, 10);
        if (end == line || *end != ',' || step > max_step) continue;
        fputs(line, out);
        kept++;
        if (last_wall) {
            /* wall_s is the last field of progress.csv */
            const char *c = strrchr(line, ',');
            if (c) *last_wall = strtod(c + 1, NULL);
        }
    }
    free(line);
    if (rewrite_end(path, tmp, in, out) != 0) return -1;
    if (rows_kept) *rows_kept = kept;
    return 0;
}

/* search.jsonl after a resume: drop the records of rounds past the checkpoint's `rounds` (a
 * process killed after a round but before the next checkpoint logged rounds that the resumed
 * run repeats), so that each round is in the file once. Measurement-only records (probe rounds,
 * round designs: a "measure" object) are numbered on their own, so they go by their env_step:
 * those logged after the checkpoint's step are repeated by the resumed run. */
static int truncate_jsonl(const char *path, uint64_t rounds, uint64_t env_steps) {
    char tmp[4200];
    FILE *in, *out;
    int opened = rewrite_begin(path, tmp, &in, &out);
    if (opened <= 0) return opened;
    char *line = NULL;
    size_t cap = 0;
    while (getline(&line, &cap, in) > 0) {
        const char *m = strstr(line, "\"measure\":{");
        if (m) {
            const char *e = strstr(line, "\"env_step\":");
            if (e && strtoull(e + 11, NULL, 10) > env_steps) continue;
        } else {
            const char *k = strstr(line, "\"round\":");
            if (k && strtoull(k + 8, NULL, 10) > rounds) continue;
        }
        fputs(line, out);
    }
    free(line);
    return rewrite_end(path, tmp, in, out);
}

static FILE *open_csv(const char *path, const char *header, bool append) {
    bool exists = access(path, F_OK) == 0;
    FILE *f = fopen(path, append ? "a" : "w");
    if (f && (!append || !exists)) fprintf(f, "%s\n", header);
    if (f) fflush(f);
    return f;
}

static void print_progress(run *r, const tfms3_stats *s, bool force) {
    if (r->quiet) return;
    double t = now_s();
    if (!force && t - r->last_print < (r->tty ? 0.5 : 10.0)) return;
    r->last_print = t;
    double el = t - r->wall0;
    uint64_t done = s->env_steps > r->start_steps ? s->env_steps - r->start_steps : 0;
    double rate = el > 0 ? (double)done / el : 0.0;
    double eta = rate > 0 && r->target_steps > s->env_steps ? (double)(r->target_steps - s->env_steps) / rate : 0.0;
    char evals[32] = "-";
    if (r->have_eval) snprintf(evals, sizeof evals, "%.1f", r->last_eval);
    fprintf(stderr,
            "%ssteps %" PRIu64 "/%" PRIu64 "  search steps %" PRIu64 " (%" PRIu64 " rounds)  episodes %" PRIu64
            "  last return %.1f  eval %s  %.0f steps/s  ETA %02d:%02d:%02d%s",
            r->tty ? "\r" : "", s->env_steps, r->target_steps, s->search_env_steps, s->search_rounds, s->episodes,
            s->last_episode_return, evals, rate,
            (int)(eta / 3600), (int)fmod(eta / 60, 60), (int)fmod(eta, 60), r->tty ? "   " : "\n");
    fflush(stderr);
}

static int on_episode(void *user, const tfms3_episode_info *info) {
    run *r = user;
    r->episodes = info->episode;
    r->last_return = info->episode_return;
    double wall = r->wall_offset + (now_s() - r->wall0);
    if (r->progress) {
        fprintf(r->progress, "%" PRIu64 ",%" PRIu64 ",%.17g,%" PRIu64 ",%.3f\n", info->env_step, info->episode,
                info->episode_return, info->length, wall);
        fflush(r->progress);
    }
    if (!r->quiet) {
        tfms3_stats s;
        memset(&s, 0, sizeof s);
        s.env_steps = info->env_step;
        s.episodes = info->episode;
        s.last_episode_return = info->episode_return;
        s.search_env_steps = info->search_env_steps;
        s.search_rounds = info->search_rounds;
        print_progress(r, &s, false);
    }
    /* Stop between episodes for a checkpoint or a signal. */
    if (g_stop) return 1;
    if (info->env_step >= r->next_checkpoint) {
        r->checkpoint_due = true;
        return 1;
    }
    return 0;
}

/* The surrogate's weights as JSON ("null" without a TabPFN-architecture surrogate); the
 * library loaded them in tfms3_agent_new. */
static void surrogate_weights(const tfms3_agent *agent, char *out, size_t cap) {
    if (tfms3_surrogate_weights(agent, out, cap, NULL) != TFMS3_OK) snprintf(out, cap, "null");
}

static int write_config_json(const char *path, const args *a, const tfms3_config *cfg, const tfms3_agent *agent) {
    size_t need = 0, cap = 1 << 16;
    char *buf = malloc(cap);
    if (!buf) return -1;
    tfms3_status st = tfms3_config_to_json(cfg, buf, cap, &need);
    if (st != TFMS3_OK && need >= cap) {
        free(buf);
        cap = need + 1;
        buf = malloc(cap);
        if (!buf) return -1;
        st = tfms3_config_to_json(cfg, buf, cap, &need);
    }
    if (st != TFMS3_OK) {
        free(buf);
        return fail_tfms3("tfms3_config_to_json", st);
    }
    char weights[2048];
    surrogate_weights(agent, weights, sizeof weights);
    char tmp[4200];
    snprintf(tmp, sizeof tmp, "%s.tmp", path);
    FILE *f = fopen(tmp, "w");
    if (!f) {
        free(buf);
        return -1;
    }
    fprintf(f,
            "{\n  \"env\": \"%s\",\n  \"variant\": \"%s\",\n  \"steps\": %" PRIu64 ",\n  \"seed\": %" PRIu64
            ",\n  \"eval_every\": %" PRIu64 ",\n  \"eval_episodes\": %u,\n  \"eval_seed\": %" PRIu64
            ",\n  \"checkpoint_every\": %" PRIu64 ",\n  \"margin_compat\": %s,\n  \"tfms3_version\": \"%s\",\n"
            "  \"mujoco_version\": \"%s\",\n  \"surrogate_weights\": %s,\n  \"config\": %s\n}\n",
            a->env_name, a->variant, a->steps, a->seed, a->eval_every, a->eval_episodes, a->seed + 100,
            a->checkpoint_every, a->margin_compat ? "true" : "false", tfms3_version(), mj_versionString(), weights, buf);
    free(buf);
    int bad = ferror(f);
    bad |= fclose(f);
    if (bad || rename(tmp, path) != 0) return -1;
    return 0;
}

static int do_eval(tfms3_agent *agent, const tfms3_env *eval_env, const args *a, run *r, FILE *evalf) {
    double mean = 0, sd = 0;
    tfms3_status st = tfms3_evaluate(agent, eval_env, a->eval_episodes, a->seed + 100, &mean, &sd);
    if (st != TFMS3_OK) return fail_tfms3("tfms3_evaluate", st);
    tfms3_stats s;
    st = tfms3_agent_stats(agent, &s);
    if (st != TFMS3_OK) return fail_tfms3("tfms3_agent_stats", st);
    fprintf(evalf, "%" PRIu64 ",%.17g,%.17g,%" PRIu64 "\n", s.env_steps, mean, sd, s.env_steps + s.search_env_steps);
    fflush(evalf);
    r->last_eval = mean;
    r->have_eval = true;
    if (!r->quiet) {
        if (r->tty) fprintf(stderr, "\n");
        fprintf(stderr, "eval at %" PRIu64 " steps: %.2f +- %.2f over %u episodes\n", s.env_steps, mean, sd,
                a->eval_episodes);
    }
    return 0;
}

static void mujoco_warning(const char *msg) { fprintf(stderr, "mujoco warning: %s\n", msg); }

/* 1 when `path` is a directory holding anything, 0 when it is missing or empty, -1 when it
 * cannot be read (or is not a directory). */
static int dir_nonempty(const char *path) {
    DIR *d = opendir(path);
    if (!d) return errno == ENOENT ? 0 : -1;
    int found = 0;
    const struct dirent *e;
    while (!found && (e = readdir(d)))
        found = strcmp(e->d_name, ".") != 0 && strcmp(e->d_name, "..") != 0;
    closedir(d);
    return found;
}

/* mkdir -p: create `path` and its missing parents. */
static int mkdir_p(const char *path) {
    char buf[4096];
    size_t n = strlen(path);
    if (n == 0 || n >= sizeof buf) {
        errno = ENAMETOOLONG;
        return -1;
    }
    memcpy(buf, path, n + 1);
    for (size_t i = 1; i <= n; i++) {
        if (buf[i] == '/' || buf[i] == '\0') {
            char c = buf[i];
            buf[i] = '\0';
            if (mkdir(buf, 0777) != 0 && errno != EEXIST) return -1;
            buf[i] = c;
        }
    }
    return 0;
}

int main(int argc, char **argv) {
    args a;
    if (parse_args(argc, argv, &a)) return 2;
    /* A typo'd --out or a rerun must not silently overwrite a finished run. */
    if (!a.resume && !a.force) {
        int ne = dir_nonempty(a.out);
        if (ne < 0) {
            fprintf(stderr, "tfms3-mujoco: --out %s: %s\n", a.out,
                    errno == ENOTDIR ? "not a directory" : strerror(errno));
            return 2;
        }
        if (ne) {
            fprintf(stderr,
                    "tfms3-mujoco: --out %s exists and is not empty: give --resume to continue its run, or --force "
                    "to overwrite it\n",
                    a.out);
            return 2;
        }
    }
    mju_user_warning = mujoco_warning;
    if (mkdir_p(a.out) != 0) {
        fprintf(stderr, "tfms3-mujoco: cannot create %s: %s\n", a.out, strerror(errno));
        return 1;
    }
    char p_ckpt[4096], p_cfg[4096], p_prog[4096], p_eval[4096], p_search[4096];
    if (path_join(p_ckpt, sizeof p_ckpt, a.out, "checkpoint.tfms3") ||
        path_join(p_cfg, sizeof p_cfg, a.out, "config.json") ||
        path_join(p_prog, sizeof p_prog, a.out, "progress.csv") ||
        path_join(p_eval, sizeof p_eval, a.out, "eval.csv") ||
        path_join(p_search, sizeof p_search, a.out, "search.jsonl")) {
        fprintf(stderr, "tfms3-mujoco: --out path too long\n");
        return 2;
    }

    char err[1024];
    gym_env *train_env = gym_env_new_by_name(a.env_name, a.assets, a.seed, err, sizeof err);
    if (!train_env) {
        fprintf(stderr, "tfms3-mujoco: %s\n", err);
        return 1;
    }
    gym_env *eval_gym = gym_env_new_by_name(a.env_name, a.assets, a.seed + 100, err, sizeof err);
    if (!eval_gym) {
        fprintf(stderr, "tfms3-mujoco: %s\n", err);
        gym_env_free(train_env);
        return 1;
    }
    gym_env_set_margin_compat(train_env, a.margin_compat);
    gym_env_set_margin_compat(eval_gym, a.margin_compat);
    tfms3_env env = gym_env_as_tfms3(train_env);
    tfms3_env eval_env = gym_env_as_tfms3(eval_gym);
    /* The search rounds' env instances (tfms3_train_parallel): each its own mjModel + mjData,
     * so that the library's threads share nothing; the training env is the first of them (it
     * is not stepped during a round). One instance: plain tfms3_train. */
    uint32_t n_search = a.search_envs;
    if (n_search == 0) {
        long cpus = sysconf(_SC_NPROCESSORS_ONLN);
        n_search = cpus < 1 ? 1 : cpus > MAX_SEARCH_ENVS ? MAX_SEARCH_ENVS : (uint32_t)cpus;
    }
    gym_env *search_gym[MAX_SEARCH_ENVS] = {NULL};
    tfms3_env search_envs[MAX_SEARCH_ENVS];
    search_envs[0] = env;
    for (uint32_t i = 1; i < n_search; i++) {
        search_gym[i] = gym_env_new_by_name(a.env_name, a.assets, a.seed + 200 + i, err, sizeof err);
        if (!search_gym[i]) {
            fprintf(stderr, "tfms3-mujoco: search env %u: %s\n", i, err);
            for (uint32_t j = 1; j < i; j++) gym_env_free(search_gym[j]);
            gym_env_free(eval_gym);
            gym_env_free(train_env);
            return 1;
        }
        gym_env_set_margin_compat(search_gym[i], a.margin_compat);
        search_envs[i] = gym_env_as_tfms3(search_gym[i]);
    }

    run r;
    memset(&r, 0, sizeof r);
    r.wall0 = now_s();
    r.tty = isatty(STDERR_FILENO);
    r.quiet = a.quiet;
    r.target_steps = a.steps;

    int rc = 1;
    tfms3_status st;
    tfms3_agent *agent = NULL;
    tfms3_config *cfg = NULL;
    FILE *evalf = NULL;
    bool resumed = false;
    if (a.resume && access(p_ckpt, F_OK) == 0) {
        st = tfms3_load(p_ckpt, &agent);
        if (st != TFMS3_OK) {
            fail_tfms3("tfms3_load", st);
            goto out;
        }
        /* The checkpoint may hold an episode in progress (e.g. the final save); its env state is
         * gone, so abandon it: training resumes with a fresh, library-seeded episode. */
        if ((st = tfms3_episode_reset(agent)) != TFMS3_OK) {
            fail_tfms3("tfms3_episode_reset", st);
            goto out;
        }
        resumed = true;
        if (a.n_sets)
            fprintf(stderr, "tfms3-mujoco: --resume: the checkpoint's configuration is used; --set ignored\n");
    } else {
        if (a.resume) fprintf(stderr, "tfms3-mujoco: --resume: no checkpoint in %s, starting fresh\n", a.out);
        /* A fresh run owns DIR's log and checkpoint: an earlier run's would otherwise be appended
         * to, or resumed from if this run is killed before its first checkpoint. */
        if ((unlink(p_search) != 0 && errno != ENOENT) || (unlink(p_ckpt) != 0 && errno != ENOENT)) {
            fprintf(stderr, "tfms3-mujoco: cannot remove the earlier run's files in %s: %s\n", a.out, strerror(errno));
            goto out;
        }
        if ((st = tfms3_config_new(&cfg)) != TFMS3_OK) {
            fail_tfms3("tfms3_config_new", st);
            goto out;
        }
        char seed_s[32];
        snprintf(seed_s, sizeof seed_s, "%" PRIu64, a.seed);
        if ((st = tfms3_config_set(cfg, "variant", a.variant)) != TFMS3_OK ||
            (st = tfms3_config_set(cfg, "seed", seed_s)) != TFMS3_OK ||
            (a.surrogate && (st = tfms3_config_set(cfg, "surrogate", a.surrogate)) != TFMS3_OK) ||
            (a.device && (st = tfms3_config_set(cfg, "tabpfn_device", a.device)) != TFMS3_OK)) {
            fail_tfms3("tfms3_config_set", st);
            goto out;
        }
        for (int i = 0; i < a.n_sets; i++) {
            char kv[512];
            snprintf(kv, sizeof kv, "%s", a.sets[i]);
            char *eq = strchr(kv, '=');
            *eq = '\0';
            if ((st = tfms3_config_set(cfg, kv, eq + 1)) != TFMS3_OK) {
                fprintf(stderr, "tfms3-mujoco: --set %s: ", a.sets[i]);
                fail_tfms3("tfms3_config_set", st);
                goto out;
            }
        }
        st = tfms3_agent_new(cfg, env.obs_dim, env.act_dim, env.act_low, env.act_high, &agent);
        if (st != TFMS3_OK) {
            fail_tfms3("tfms3_agent_new", st);
            goto out;
        }
        if (write_config_json(p_cfg, &a, cfg, agent) != 0) {
            fprintf(stderr, "tfms3-mujoco: cannot write %s\n", p_cfg);
            goto out;
        }
    }
    if (!a.quiet) {
        char weights[2048];
        surrogate_weights(agent, weights, sizeof weights);
        if (strcmp(weights, "null") != 0) printf("surrogate weights: %s\n", weights);
    }
    if ((st = tfms3_search_log_path(agent, p_search)) != TFMS3_OK) {
        fail_tfms3("tfms3_search_log_path", st);
        goto out;
    }

    tfms3_stats s;
    if ((st = tfms3_agent_stats(agent, &s)) != TFMS3_OK) {
        fail_tfms3("tfms3_agent_stats", st);
        goto out;
    }
    r.start_steps = s.env_steps;
    if (resumed) {
        if (truncate_csv(p_prog, s.env_steps, &r.wall_offset, NULL) || truncate_csv(p_eval, s.env_steps, NULL, NULL) ||
            truncate_jsonl(p_search, s.search_rounds, s.env_steps)) {
            fprintf(stderr, "tfms3-mujoco: cannot rewrite the CSV and search.jsonl files in %s\n", a.out);
            goto out;
        }
        fprintf(stderr, "tfms3-mujoco: resumed from %s at %" PRIu64 " steps, %" PRIu64 " episodes\n", p_ckpt,
                s.env_steps, s.episodes);
    }
    r.progress = open_csv(p_prog, "env_step,episode,return,length,wall_s", resumed);
    evalf = open_csv(p_eval, "env_step,eval_mean,eval_std,total_env_steps", resumed);
    if (!r.progress || !evalf) {
        fprintf(stderr, "tfms3-mujoco: cannot open the CSV files in %s\n", a.out);
        goto out;
    }

    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sa.sa_flags = SA_RESETHAND; /* a second signal kills at once */
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);

    const uint64_t ce = a.checkpoint_every ? a.checkpoint_every : UINT64_MAX;
    r.next_checkpoint = s.env_steps + ce;
    uint64_t next_eval = UINT64_MAX;
    if (a.eval_every) {
        next_eval = (s.env_steps / a.eval_every + 1) * a.eval_every;
        if (!resumed && do_eval(agent, &eval_env, &a, &r, evalf)) goto out;
    }
    while (s.env_steps < a.steps && !g_stop) {
        uint64_t until = a.steps < next_eval ? a.steps : next_eval;
        st = n_search > 1 ? tfms3_train_parallel(agent, &env, search_envs, n_search, until - s.env_steps, on_episode, &r)
                          : tfms3_train(agent, &env, until - s.env_steps, on_episode, &r);
        if (st != TFMS3_OK && st != TFMS3_INTERRUPTED) {
            fail_tfms3("tfms3_train", st);
            goto out;
        }
        if ((st = tfms3_agent_stats(agent, &s)) != TFMS3_OK) {
            fail_tfms3("tfms3_agent_stats", st);
            goto out;
        }
        if (r.checkpoint_due) {
            r.checkpoint_due = false;
            if ((st = tfms3_save(agent, p_ckpt)) != TFMS3_OK) {
                fail_tfms3("tfms3_save", st);
                goto out;
            }
            r.next_checkpoint = s.env_steps + ce;
        }
        if (s.env_steps >= next_eval) {
            if (do_eval(agent, &eval_env, &a, &r, evalf)) goto out;
            next_eval += a.eval_every;
        }
        if (s.env_steps < a.steps) print_progress(&r, &s, false);
    }
    if (g_stop) fprintf(stderr, "\ntfms3-mujoco: interrupted at %" PRIu64 " steps\n", s.env_steps);
    else if (a.eval_every && a.steps % a.eval_every != 0 && do_eval(agent, &eval_env, &a, &r, evalf))
        goto out;
    /* A final checkpoint. After an interruption inside an episode this state is mid-episode;
     * a resumed run still starts a fresh episode with a fresh env. */
    if ((st = tfms3_save(agent, p_ckpt)) != TFMS3_OK) {
        fail_tfms3("tfms3_save", st);
        goto out;
    }
    print_progress(&r, &s, true);
    if (!a.quiet) fprintf(stderr, "\n");
    rc = g_stop ? 130 : 0;
out:
    if (r.progress) fclose(r.progress);
    if (evalf) fclose(evalf);
    tfms3_agent_free(agent);
    tfms3_config_free(cfg);
    for (uint32_t i = 1; i < n_search; i++) gym_env_free(search_gym[i]);
    gym_env_free(eval_gym);
    gym_env_free(train_env);
    return rc;
}
