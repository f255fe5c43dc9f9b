/*
 * fuzz/fmu_state.c: crafted bytes for fmi2DeSerializeFMUstate of the controller FMU (issue 33).
 *
 *   fuzz_fmu_state SECONDS
 *
 * Built by make/fmu.mk against the point-mass controller's fmu_model.h, with the controller's
 * own C (controller.c, fmu_common.c) and libtfms3.a, under AddressSanitizer + UBSan; part of
 * `make fuzz-loader`. gcc has no libFuzzer, so this is a plain mutation fuzzer (deterministic
 * xorshift, seeded with real states): first every byte of the fields outside the agent's
 * checkpoint (which has a CRC and its own fuzzer, fuzz/run.sh) set to a list of values, then
 * random mutations (bit flips, values at the fields, truncation, extension, length fields)
 * until SECONDS have passed.
 *
 * Each input goes to a fresh instance: fmi2DeSerializeFMUstate; if it is accepted,
 * fmi2SetFMUstate, a few fmi2DoStep calls, the getters and a new fmi2GetFMUstate. The oracle is
 * that nothing crashes, nothing trips the sanitizers and nothing blocks (an alarm aborts), and
 * that an accepted state can always be set and stepped. Exit 0 when clean.
 */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <signal.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "fmu_common.h"

static void quiet_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                         fmi2String message, ...) {
    (void)env, (void)name, (void)status, (void)category, (void)message;
}

static const fmi2CallbackFunctions CB = {quiet_logger, calloc, free, NULL, NULL};

static fmi2Component instance(const char *resources) {
    fmi2Component c = fmi2Instantiate("fuzz", fmi2CoSimulation, FMU_GUID, resources, &CB, fmi2False, fmi2False);
    if (!c) {
        fprintf(stderr, "fmi2Instantiate failed\n");
        exit(2);
    }
    /* Small and fast: no library-default 1e6-transition buffer to allocate at every load. */
    fmi2ValueReference vr[] = {FMU_VR_SYNC, FMU_VR_START_STEPS, FMU_VR_BATCH_SIZE, FMU_VR_BUFFER_SIZE};
    fmi2Integer iv[] = {0, 10, 8, 500};
    fmi2SetBoolean(c, vr, 1, iv);
    fmi2SetInteger(c, vr + 1, 3, iv + 1);
    return c;
}

static void steps(fmi2Component c, int n, double t0) {
    fmi2ValueReference in[] = {FMU_VR_OBS, FMU_VR_REWARD};
    fmi2ValueReference out[] = {FMU_VR_ACTION, FMU_VR_ENV_STEPS};
    for (int k = 0; k < n; k++) {
        fmi2Real v[] = {0.1 * k, -0.01 * k}, o[2];
        fmi2SetReal(c, in, 2, v);
        fmi2DoStep(c, t0 + 0.1 * k, 0.1, fmi2True);
        fmi2GetReal(c, out, 2, o);
    }
}

typedef struct blob {
    unsigned char *p;
    size_t n;
} blob;

static blob serialize(fmi2Component c) {
    fmi2FMUstate s = NULL;
    blob b = {NULL, 0};
    if (fmi2GetFMUstate(c, &s) != fmi2OK) return b;
    if (fmi2SerializedFMUstateSize(c, s, &b.n) == fmi2OK) {
        b.p = malloc(b.n);
        if (!b.p || fmi2SerializeFMUstate(c, s, (fmi2Byte *)b.p, b.n) != fmi2OK) {
            free(b.p);
            b.p = NULL;
        }
    }
    fmi2FreeFMUstate(c, &s);
    return b;
}

static uint64_t rng = 0x9E3779B97F4A7C15ull;
static uint64_t next(void) {
    rng ^= rng << 13;
    rng ^= rng >> 7;
    rng ^= rng << 17;
    return rng;
}

static long execs, accepted;

/* One input: deserialize into a fresh instance, and use it as a host would if accepted. */
static void run_one(const unsigned char *p, size_t n) {
    fmi2Component c = instance("");
    fmi2FMUstate s = NULL;
    execs++;
    if (fmi2DeSerializeFMUstate(c, (const fmi2Byte *)p, n, &s) == fmi2OK) {
        accepted++;
        if (fmi2SetFMUstate(c, s) != fmi2OK) {
            fprintf(stderr, "an accepted state could not be set (input of %zu bytes)\n", n);
            FILE *f = fopen("artifacts/fmu_state-unsettable.bin", "wb");
            if (f) fwrite(p, 1, n, f), fclose(f);
            exit(1);
        }
        steps(c, 3, 100.0);
        blob b = serialize(c);
        free(b.p);
        fmi2FreeFMUstate(c, &s);
    }
    fmi2FreeInstance(c);
}

static void on_alarm(int sig) {
    (void)sig;
    static const char m[] = "an input blocked for 30 s\n";
    (void)!write(2, m, sizeof m - 1);
    abort();
}

int main(int argc, char **argv) {
    double secs = argc > 1 ? atof(argv[1]) : 30;
    signal(SIGALRM, on_alarm);
    /* Seeds: before initialization (no agent), after initialization, trained, terminated. */
    blob seeds[4];
    fmi2Component a = instance("");
    seeds[0] = serialize(a);
    fmi2SetupExperiment(a, fmi2False, 0, 0, fmi2False, 0);
    fmi2EnterInitializationMode(a);
    fmi2ExitInitializationMode(a);
    seeds[1] = serialize(a);
    steps(a, 40, 0);
    seeds[2] = serialize(a);
    fmi2Terminate(a);
    seeds[3] = serialize(a);
    fmi2FreeInstance(a);
    for (int k = 0; k < 4; k++) {
        if (!seeds[k].p) {
            fprintf(stderr, "seed %d: fmi2GetFMUstate failed\n", k);
            return 2;
        }
        alarm(30);
        run_one(seeds[k].p, seeds[k].n); /* the seeds themselves are accepted */
    }
    if (accepted != 4) {
        fprintf(stderr, "only %ld of the 4 seed states were accepted\n", accepted);
        return 1;
    }
    /* The fields before the agent's checkpoint: the common header (magic ... model length),
     * the agent flag and ctrl_state: all of the state taken before initialization. */
    size_t head = 4 + 64 + 4 + 8 + 8 * FMU_NUM_VARS + 4 * FMU_NUM_VARS + 8;
    size_t fields = seeds[0].n;
    struct timespec t0, t;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    if (fields > 2048) return 2;
    size_t maxn = 0;
    for (int k = 0; k < 4; k++) maxn = seeds[k].n > maxn ? seeds[k].n : maxn;
    unsigned char *buf = malloc(maxn + 4096);
    static const unsigned char vals[] = {0x00, 0x01, 0x02, 0x03, 0x04, 0x7f, 0x80, 0xff};
    /* Systematic (at most half the time): every field byte of the no-agent and the trained seed
     * to each value, the trained seed's agent flag and ctrl_state first. */
    size_t order[2048];
    size_t norder = 0;
    for (size_t i = head; i < fields; i++) order[norder++] = i;
    for (size_t i = 0; i < head; i++) order[norder++] = i;
    for (int k = 0; k < 4; k += 2) {
        for (size_t j = 0; j < norder && order[j] < seeds[k].n; j++) {
            size_t i = order[j];
            clock_gettime(CLOCK_MONOTONIC, &t);
            if ((double)(t.tv_sec - t0.tv_sec) + 1e-9 * (double)(t.tv_nsec - t0.tv_nsec) >= secs / 2) break;
            for (size_t v = 0; v < sizeof vals; v++) {
                if (seeds[k].p[i] == vals[v]) continue;
                memcpy(buf, seeds[k].p, seeds[k].n);
                buf[i] = vals[v];
                alarm(30);
                run_one(buf, seeds[k].n);
            }
        }
    }
    long systematic = execs;
    /* Random until the time is up. */
    static const double dvals[] = {0.0, -0.0, 1.0, -1.0, NAN, INFINITY, -INFINITY, 1e308, 9.3e18, 0.5};
    for (;;) {
        clock_gettime(CLOCK_MONOTONIC, &t);
        if ((double)(t.tv_sec - t0.tv_sec) + 1e-9 * (double)(t.tv_nsec - t0.tv_nsec) >= secs) break;
        const blob *s = &seeds[next() % 4];
        size_t n = s->n;
        memcpy(buf, s->p, n);
        int muts = 1 + (int)(next() % 4);
        for (int m = 0; m < muts; m++) {
            size_t span = (next() % 4) ? (fields < n ? fields : n) : n;
            if (span < 8) span = 8; /* a truncated input: the writes below stay inside buf */
            switch (next() % 6) {
            case 0: buf[next() % span] ^= (unsigned char)(1u << (next() % 8)); break;
            case 1: buf[next() % span] = (unsigned char)next(); break;
            case 2: { /* an interesting double at an 8-aligned field offset */
                size_t at = (next() % (span / 8)) * 8;
                if (at + 8 <= n) memcpy(buf + at, &dvals[next() % (sizeof dvals / sizeof dvals[0])], 8);
                break;
            }
            case 3: { /* an interesting 32-bit integer at a 4-aligned offset */
                static const int32_t ivals[] = {0, 1, 2, 3, 4, 5, -1, 0x7fffffff, (int32_t)0x80000000};
                size_t at = (next() % (span / 4)) * 4;
                if (at + 4 <= n) memcpy(buf + at, &ivals[next() % (sizeof ivals / sizeof ivals[0])], 4);
                break;
            }
            case 4: n = next() % (n + 1); break; /* truncate */
            case 5: { /* extend, and perhaps patch the model length to match */
                size_t add = next() % 256;
                if (n + add > s->n + 4096) add = 0;
                for (size_t i = 0; i < add; i++) buf[n + i] = (unsigned char)next();
                n += add;
                if ((next() % 2) && n >= head) {
                    uint64_t ml = n - head;
                    memcpy(buf + head - 8, &ml, 8);
                }
                break;
            }
            }
        }
        alarm(30);
        run_one(buf, n);
    }
    alarm(0);
    printf("fmi2DeSerializeFMUstate fuzzing: %ld inputs (%ld systematic), %ld accepted, no crash\n", execs, systematic,
           accepted);
    free(buf);
    for (int k = 0; k < 4; k++) free(seeds[k].p);
    return 0;
}
