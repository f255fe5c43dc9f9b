/*
 * fmu_common.c: the 34 fmi2 functions of an FMI 2.0 Co-Simulation FMU, generic over the
 * variable table of fmu_model.h; model specifics go through the hooks of fmu_common.h.
 *
 * Unsupported functions (Model Exchange, directional derivatives, input derivatives,
 * asynchronous steps) return fmi2Error and log why. FMU states hold a copy of every
 * variable value plus the model's own serialized state (model_get_state).
 */
#define _POSIX_C_SOURCE 200809L
#include "fmu_common.h"

#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define FMU_STATE_MAGIC 0x544d5346u /* "FSMT" */

/* ---- helpers ------------------------------------------------------------------------ */

void fmu_log(fmu_instance *c, fmi2Status status, const char *fmt, ...) {
    if (!c || !c->cb.logger) return;
    if (status == fmi2OK && !c->logging_on) return;
    char msg[2048], esc[4096];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    /* The logger's message is a printf format (FMI 2.0 2.1.5): escape '%'. */
    size_t k = 0;
    for (const char *p = msg; *p && k + 2 < sizeof esc; p++) {
        if (*p == '%') esc[k++] = '%';
        esc[k++] = *p;
    }
    esc[k] = 0;
    const char *cat = status == fmi2OK ? "logEvents" : (status == fmi2Warning ? "logStatusWarning" : "logStatusError");
    c->cb.logger(c->cb.componentEnvironment, c->name ? c->name : "?", status, cat, esc);
}

int fmu_resource_path(const fmu_instance *c, const char *rel, char *buf, size_t len) {
    if (!c->resource_dir || !c->resource_dir[0]) return -1;
    int n = snprintf(buf, len, "%s/%s", c->resource_dir, rel);
    return (n < 0 || (size_t)n >= len) ? -1 : 0;
}

static char *dup_str(const char *s) {
    size_t n = strlen(s) + 1;
    char *d = malloc(n);
    if (d) memcpy(d, s, n);
    return d;
}

static int hexval(char ch) {
    if (ch >= '0' && ch <= '9') return ch - '0';
    if (ch >= 'a' && ch <= 'f') return ch - 'a' + 10;
    if (ch >= 'A' && ch <= 'F') return ch - 'A' + 10;
    return -1;
}

/* "file:///a/b%20c/" or "file:/a/b" or "file://localhost/a" -> "/a/b c" (malloc'ed). */
static char *uri_to_path(const char *uri) {
    if (!uri) return dup_str("");
    const char *p = uri;
    if (strncmp(p, "file://localhost/", 17) == 0) p += 16;
    else if (strncmp(p, "file:///", 8) == 0) p += 7;
    else if (strncmp(p, "file:/", 6) == 0) p += 5;
    else if (strncmp(p, "file:", 5) == 0) return dup_str("");
    char *out = malloc(strlen(p) + 1);
    if (!out) return NULL;
    size_t k = 0;
    for (; *p; p++) {
        if (*p == '%' && hexval(p[1]) >= 0 && hexval(p[2]) >= 0) {
            out[k++] = (char)(hexval(p[1]) * 16 + hexval(p[2]));
            p += 2;
        } else {
            out[k++] = *p;
        }
    }
    while (k > 1 && out[k - 1] == '/') k--;
    out[k] = 0;
    return out;
}

static void set_start_values(fmu_instance *c) {
    for (int v = 0; v < FMU_NUM_VARS; v++) {
        c->r[v] = FMU_VARS[v].start_real;
        c->i[v] = FMU_VARS[v].start_int;
        free(c->s[v]);
        c->s[v] = FMU_VARS[v].type == FMU_STRING ? dup_str(FMU_VARS[v].start_string) : NULL;
    }
}

static fmu_instance *inst(fmi2Component comp) { return (fmu_instance *)comp; }

/* Checks the state machine; logs and returns 0 if `fn` is not allowed now. */
static int allowed(fmu_instance *c, const char *fn, unsigned phases) {
    if (!c) return 0;
    if (phases & (1u << c->phase)) return 1;
    static const char *names[] = {"instantiated", "initialization mode", "step mode", "terminated", "error"};
    fmu_log(c, fmi2Error, "%s is not allowed in state '%s'", fn, names[c->phase]);
    return 0;
}
#define P(x) (1u << (x))
#define ANY_BUT_ERROR (P(FMU_ST_INSTANTIATED) | P(FMU_ST_INIT) | P(FMU_ST_STEP) | P(FMU_ST_TERMINATED))
#define ANY_PHASE (ANY_BUT_ERROR | P(FMU_ST_ERROR))

static int check_vr(fmu_instance *c, const char *fn, fmi2ValueReference vr, fmu_type type) {
    if (vr >= FMU_NUM_VARS) {
        fmu_log(c, fmi2Error, "%s: unknown value reference %u", fn, (unsigned)vr);
        return 0;
    }
    fmu_type t = FMU_VARS[vr].type;
    if (t != type) {
        fmu_log(c, fmi2Error, "%s: value reference %u (%s) has another type", fn, (unsigned)vr, FMU_VARS[vr].name);
        return 0;
    }
    return 1;
}

/* Whether the variable may be set now (FMI 2.0 Table 2.2.8 for Co-Simulation). */
static int settable(fmu_instance *c, const char *fn, fmi2ValueReference vr) {
    const fmu_var *v = &FMU_VARS[vr];
    if (v->causality == FMU_OUTPUT) {
        fmu_log(c, fmi2Error, "%s: '%s' is an output and cannot be set", fn, v->name);
        return 0;
    }
    if (v->causality == FMU_PARAMETER && c->phase != FMU_ST_INSTANTIATED && c->phase != FMU_ST_INIT) {
        fmu_log(c, fmi2Error, "%s: fixed parameter '%s' can only be set before initialization ends", fn, v->name);
        return 0;
    }
    return 1;
}

static fmi2Status fail(fmu_instance *c) {
    if (c) c->phase = FMU_ST_ERROR;
    return fmi2Error;
}

/* ---- inquiry, logging ---------------------------------------------------------------- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    (void)nCategories;
    (void)categories;
    fmu_instance *c = inst(comp);
    if (!c) return fmi2Error;
    c->logging_on = loggingOn ? 1 : 0;
    return fmi2OK;
}

/* ---- life cycle ---------------------------------------------------------------------- */

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)visible;
    if (!functions || !functions->logger) return NULL; /* nobody to tell why */
    fmu_instance tmp;
    memset(&tmp, 0, sizeof tmp);
    tmp.cb = *functions;
    tmp.name = (char *)(instanceName ? instanceName : FMU_MODEL_IDENTIFIER);
    if (!instanceName || !instanceName[0]) {
        fmu_log(&tmp, fmi2Error, "fmi2Instantiate: missing instance name");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        fmu_log(&tmp, fmi2Error, "fmi2Instantiate: %s supports Co-Simulation only, not Model Exchange",
                FMU_MODEL_IDENTIFIER);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, FMU_GUID) != 0) {
        fmu_log(&tmp, fmi2Error, "fmi2Instantiate: GUID %s does not match this binary's %s "
                "(modelDescription.xml and binary from different builds?)", fmuGUID ? fmuGUID : "(null)", FMU_GUID);
        return NULL;
    }
    fmu_instance *c = calloc(1, sizeof *c);
    if (!c) {
        fmu_log(&tmp, fmi2Error, "fmi2Instantiate: out of memory");
        return NULL;
    }
    c->cb = *functions;
    c->logging_on = loggingOn ? 1 : 0;
    c->name = dup_str(instanceName);
    c->resource_dir = uri_to_path(fmuResourceLocation);
    if (!c->name || !c->resource_dir) {
        fmu_log(&tmp, fmi2Error, "fmi2Instantiate: out of memory");
        free(c->name);
        free(c->resource_dir);
        free(c);
        return NULL;
    }
    set_start_values(c);
    c->phase = FMU_ST_INSTANTIATED;
    fmu_log(c, fmi2OK, "instantiated %s, resources at '%s'", FMU_MODEL_IDENTIFIER, c->resource_dir);
    return c;
}

void fmi2FreeInstance(fmi2Component comp) {
    fmu_instance *c = inst(comp);
    if (!c) return;
    model_free(c);
    for (int v = 0; v < FMU_NUM_VARS; v++) free(c->s[v]);
    free(c->resource_dir);
    free(c->name);
    free(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    fmu_instance *c = inst(comp);
    if (!allowed(c, "fmi2SetupExperiment", P(FMU_ST_INSTANTIATED))) return fmi2Error;
    if (!isfinite(startTime)) {
        fmu_log(c, fmi2Error, "fmi2SetupExperiment: start time %g is not finite", startTime);
        return fmi2Error;
    }
    c->time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component comp) {
    fmu_instance *c = inst(comp);
    if (!allowed(c, "fmi2EnterInitializationMode", P(FMU_ST_INSTANTIATED))) return fmi2Error;
    c->phase = FMU_ST_INIT;
    c->init_outputs_stale = 1;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component comp) {
    fmu_instance *c = inst(comp);
    if (!allowed(c, "fmi2ExitInitializationMode", P(FMU_ST_INIT))) return fmi2Error;
    fmi2Status s = model_init(c);
    if (s > fmi2Warning) {
        model_free(c);
        return fail(c);
    }
    c->phase = FMU_ST_STEP;
    return s;
}

fmi2Status fmi2Terminate(fmi2Component comp) {
    fmu_instance *c = inst(comp);
    if (!allowed(c, "fmi2Terminate", P(FMU_ST_STEP))) return fmi2Error;
    fmi2Status s = model_terminate(c);
    c->phase = FMU_ST_TERMINATED;
    return s;
}

fmi2Status fmi2Reset(fmi2Component comp) {
    fmu_instance *c = inst(comp);
    if (!c) return fmi2Error;
    model_free(c);
    set_start_values(c);
    c->time = 0;
    c->phase = FMU_ST_INSTANTIATED;
    return fmi2OK;
}

/* ---- get / set ----------------------------------------------------------------------- */

/* In initialization mode the outputs hold their initial values: the first getter that reads one
 * after a variable was set has the model compute them (model_initial_outputs). A failure there
 * (an invalid parameter) is the error fmi2ExitInitializationMode would report. */
static int initial_outputs(fmu_instance *c, const char *fn, const fmi2ValueReference vr[], size_t nvr) {
    if (c->phase != FMU_ST_INIT || !c->init_outputs_stale) return 1;
    int reads_output = 0;
    for (size_t k = 0; k < nvr; k++) reads_output |= FMU_VARS[vr[k]].causality == FMU_OUTPUT;
    if (!reads_output) return 1;
    c->init_outputs_stale = 0;
    if (model_initial_outputs(c) > fmi2Warning) { /* the hook leaves c->model NULL either way */
        fmu_log(c, fmi2Error, "%s: an output read in initialization mode is computed from the values set so far, "
                "and that failed for the reason logged before this message", fn);
        fail(c);
        return 0;
    }
    return 1;
}

#define GETTER(fn, ctype, ftype, expr)                                                               \
    fmi2Status fn(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, ctype value[]) {   \
        fmu_instance *c = inst(comp);                                                               \
        if (!allowed(c, #fn, ANY_PHASE)) return fmi2Error; /* FMI 2.0: also in the error state */  \
        if (nvr > 0 && (!vr || !value)) {                                                           \
            fmu_log(c, fmi2Error, #fn ": NULL array");                                             \
            return fmi2Error;                                                                       \
        }                                                                                           \
        for (size_t k = 0; k < nvr; k++)                                                            \
            if (!check_vr(c, #fn, vr[k], ftype)) return fmi2Error;                                  \
        if (!initial_outputs(c, #fn, vr, nvr)) return fmi2Error;                                    \
        for (size_t k = 0; k < nvr; k++) value[k] = expr;                                           \
        return fmi2OK;                                                                              \
    }

GETTER(fmi2GetReal, fmi2Real, FMU_REAL, c->r[vr[k]])
GETTER(fmi2GetInteger, fmi2Integer, FMU_INTEGER, c->i[vr[k]])
GETTER(fmi2GetBoolean, fmi2Boolean, FMU_BOOLEAN, c->i[vr[k]] ? fmi2True : fmi2False)
GETTER(fmi2GetString, fmi2String, FMU_STRING, c->s[vr[k]])

#define SETTER(fn, ctype, ftype, stmt)                                                                   \
    fmi2Status fn(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const ctype value[]) { \
        fmu_instance *c = inst(comp);                                                                   \
        if (!allowed(c, #fn, P(FMU_ST_INSTANTIATED) | P(FMU_ST_INIT) | P(FMU_ST_STEP))) return fmi2Error; \
        if (nvr > 0 && (!vr || !value)) {                                                               \
            fmu_log(c, fmi2Error, #fn ": NULL array");                                                 \
            return fmi2Error;                                                                           \
        }                                                                                               \
        for (size_t k = 0; k < nvr; k++)                                                                \
            if (!check_vr(c, #fn, vr[k], ftype) || !settable(c, #fn, vr[k])) return fmi2Error;          \
        c->init_outputs_stale = 1;                                                                      \
        for (size_t k = 0; k < nvr; k++) {                                                              \
            stmt;                                                                                       \
        }                                                                                               \
        return fmi2OK;                                                                                  \
    }

SETTER(fmi2SetReal, fmi2Real, FMU_REAL, c->r[vr[k]] = value[k])
SETTER(fmi2SetInteger, fmi2Integer, FMU_INTEGER, c->i[vr[k]] = value[k])
SETTER(fmi2SetBoolean, fmi2Boolean, FMU_BOOLEAN, c->i[vr[k]] = value[k] ? 1 : 0)
SETTER(fmi2SetString, fmi2String, FMU_STRING, {
    char *d = dup_str(value[k] ? value[k] : "");
    if (!d) {
        fmu_log(c, fmi2Error, "fmi2SetString: out of memory");
        return fmi2Error;
    }
    free(c->s[vr[k]]);
    c->s[vr[k]] = d;
})

/* ---- FMU state ----------------------------------------------------------------------- */

typedef struct fmu_saved_state {
    uint32_t magic;
    fmu_phase phase;
    double time;
    double r[FMU_NUM_VARS];
    int i[FMU_NUM_VARS];
    size_t model_len;
    unsigned char *model_buf;
} fmu_saved_state;

fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *state) {
    fmu_instance *c = inst(comp);
    /* FMI 2.0 allows fmi2GetFMUstate in the error state (to inspect what failed). */
    if (!allowed(c, "fmi2GetFMUstate", ANY_PHASE)) return fmi2Error;
    if (!state) {
        fmu_log(c, fmi2Error, "fmi2GetFMUstate: NULL state pointer");
        return fmi2Error;
    }
    unsigned char *buf = NULL;
    size_t len = 0;
    if (model_get_state(c, &buf, &len) != fmi2OK) return fmi2Error;
    fmu_saved_state *s = *state ? (fmu_saved_state *)*state : calloc(1, sizeof *s);
    if (!s) {
        free(buf);
        fmu_log(c, fmi2Error, "fmi2GetFMUstate: out of memory");
        return fmi2Error;
    }
    free(s->model_buf);
    s->magic = FMU_STATE_MAGIC;
    s->phase = c->phase;
    s->time = c->time;
    memcpy(s->r, c->r, sizeof s->r);
    memcpy(s->i, c->i, sizeof s->i);
    s->model_buf = buf;
    s->model_len = len;
    *state = s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate state) {
    fmu_instance *c = inst(comp);
    if (!allowed(c, "fmi2SetFMUstate", ANY_BUT_ERROR)) return fmi2Error;
    fmu_saved_state *s = (fmu_saved_state *)state;
    if (!s || s->magic != FMU_STATE_MAGIC) {
        fmu_log(c, fmi2Error, "fmi2SetFMUstate: not a state of this FMU");
        return fmi2Error;
    }
    if (model_set_state(c, s->phase, s->model_buf, s->model_len) != fmi2OK) return fmi2Error;
    c->phase = s->phase;
    c->time = s->time;
    memcpy(c->r, s->r, sizeof s->r);
    memcpy(c->i, s->i, sizeof s->i);
    c->init_outputs_stale = 1;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *state) {
    (void)comp;
    if (!state || !*state) return fmi2OK;
    fmu_saved_state *s = (fmu_saved_state *)*state;
    free(s->model_buf);
    free(s);
    *state = NULL;
    return fmi2OK;
}

/* Serialized layout: magic, GUID (fixed 64 bytes), phase, time, r[], i[], model_len, model bytes. */
#define GUID_FIELD 64
static size_t header_size(void) {
    return sizeof(uint32_t) + GUID_FIELD + sizeof(int32_t) + sizeof(double) + sizeof(double) * FMU_NUM_VARS +
           sizeof(int32_t) * FMU_NUM_VARS + sizeof(uint64_t);
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate state, size_t *size) {
    fmu_instance *c = inst(comp);
    fmu_saved_state *s = (fmu_saved_state *)state;
    if (!c || !s || s->magic != FMU_STATE_MAGIC || !size) {
        fmu_log(c, fmi2Error, "fmi2SerializedFMUstateSize: invalid state or NULL size");
        return fmi2Error;
    }
    *size = header_size() + s->model_len;
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate state, fmi2Byte out[], size_t size) {
    fmu_instance *c = inst(comp);
    fmu_saved_state *s = (fmu_saved_state *)state;
    if (!c || !s || s->magic != FMU_STATE_MAGIC || !out || size != header_size() + s->model_len) {
        fmu_log(c, fmi2Error, "fmi2SerializeFMUstate: invalid state, NULL buffer or wrong size");
        return fmi2Error;
    }
    unsigned char *p = (unsigned char *)out;
    char guid[GUID_FIELD] = {0};
    strncpy(guid, FMU_GUID, GUID_FIELD - 1);
    int32_t phase = (int32_t)s->phase;
    uint64_t ml = s->model_len;
    memcpy(p, &s->magic, 4), p += 4;
    memcpy(p, guid, GUID_FIELD), p += GUID_FIELD;
    memcpy(p, &phase, 4), p += 4;
    memcpy(p, &s->time, 8), p += 8;
    memcpy(p, s->r, sizeof(double) * FMU_NUM_VARS), p += sizeof(double) * FMU_NUM_VARS;
    for (int v = 0; v < FMU_NUM_VARS; v++) {
        int32_t x = s->i[v];
        memcpy(p, &x, 4), p += 4;
    }
    memcpy(p, &ml, 8), p += 8;
    if (ml) memcpy(p, s->model_buf, ml);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte in[], size_t size, fmi2FMUstate *state) {
    fmu_instance *c = inst(comp);
    if (!c || !in || !state || size < header_size()) {
        fmu_log(c, fmi2Error, "fmi2DeSerializeFMUstate: NULL argument or buffer too short");
        return fmi2Error;
    }
    const unsigned char *p = (const unsigned char *)in;
    uint32_t magic;
    char guid[GUID_FIELD];
    int32_t phase;
    uint64_t ml;
    memcpy(&magic, p, 4), p += 4;
    memcpy(guid, p, GUID_FIELD), p += GUID_FIELD;
    guid[GUID_FIELD - 1] = 0;
    if (magic != FMU_STATE_MAGIC || strcmp(guid, FMU_GUID) != 0) {
        fmu_log(c, fmi2Error, "fmi2DeSerializeFMUstate: not a serialized state of this FMU (GUID %s)", FMU_GUID);
        return fmi2Error;
    }
    fmu_saved_state *s = calloc(1, sizeof *s);
    if (!s) return fmi2Error;
    memcpy(&phase, p, 4), p += 4;
    memcpy(&s->time, p, 8), p += 8;
    memcpy(s->r, p, sizeof(double) * FMU_NUM_VARS), p += sizeof(double) * FMU_NUM_VARS;
    for (int v = 0; v < FMU_NUM_VARS; v++) {
        int32_t x;
        memcpy(&x, p, 4), p += 4;
        s->i[v] = x;
    }
    memcpy(&ml, p, 8), p += 8;
    if (phase < FMU_ST_INSTANTIATED || phase > FMU_ST_ERROR || ml != size - header_size()) {
        free(s);
        fmu_log(c, fmi2Error, "fmi2DeSerializeFMUstate: corrupt or truncated state");
        return fmi2Error;
    }
    /* Every field is checked, as a checkpoint's are: a state is bytes from anywhere. */
    const char *bad = NULL;
    int bad_vr = -1;
    if (!isfinite(s->time)) bad = "its time is not finite";
    for (int v = 0; v < FMU_NUM_VARS && !bad; v++) {
        if (FMU_VARS[v].type == FMU_BOOLEAN && s->i[v] != 0 && s->i[v] != 1) bad = "a Boolean is neither 0 nor 1";
        else if (FMU_VARS[v].type == FMU_REAL && FMU_VARS[v].causality == FMU_OUTPUT && !isfinite(s->r[v]))
            bad = "an output is not finite";
        if (bad) bad_vr = v;
    }
    if (bad) {
        fmu_log(c, fmi2Error, "fmi2DeSerializeFMUstate: corrupt state: %s%s%s", bad, bad_vr >= 0 ? ": " : "",
                bad_vr >= 0 ? FMU_VARS[bad_vr].name : "");
        free(s);
        return fmi2Error;
    }
    if (model_check_state(c, (fmu_phase)phase, p, (size_t)ml) != fmi2OK) {
        free(s);
        return fmi2Error;
    }
    s->phase = (fmu_phase)phase;
    s->model_len = (size_t)ml;
    s->model_buf = ml ? malloc(ml) : NULL;
    if (ml && !s->model_buf) {
        free(s);
        return fmi2Error;
    }
    if (ml) memcpy(s->model_buf, p, ml);
    s->magic = FMU_STATE_MAGIC;
    if (*state) fmi2FreeFMUstate(comp, state);
    *state = s;
    return fmi2OK;
}

/* ---- co-simulation ------------------------------------------------------------------- */

fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    fmu_instance *c = inst(comp);
    if (!allowed(c, "fmi2DoStep", P(FMU_ST_STEP))) return fmi2Error;
    if (!(communicationStepSize > 0)) {
        fmu_log(c, fmi2Error, "fmi2DoStep: communication step size %g must be > 0", communicationStepSize);
        return fmi2Error;
    }
    if (!isfinite(communicationStepSize) || !isfinite(currentCommunicationPoint) ||
        !isfinite(currentCommunicationPoint + communicationStepSize)) {
        /* A non-finite time would be kept and reported by fmi2LastSuccessfulTime. */
        fmu_log(c, fmi2Error, "fmi2DoStep: communication point %g and step size %g must be finite",
                currentCommunicationPoint, communicationStepSize);
        return fmi2Error;
    }
    fmi2Status s = model_step(c, currentCommunicationPoint, communicationStepSize);
    if (s > fmi2Warning) return fail(c);
    c->time = currentCommunicationPoint + communicationStepSize;
    return s;
}

fmi2Status fmi2CancelStep(fmi2Component comp) {
    fmu_log(inst(comp), fmi2Error, "fmi2CancelStep: steps are synchronous, nothing to cancel");
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Status *value) {
    (void)s;
    (void)value;
    fmu_log(inst(comp), fmi2Error, "fmi2GetStatus: no asynchronous step is pending");
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Real *value) {
    fmu_instance *c = inst(comp);
    if (c && value && s == fmi2LastSuccessfulTime) {
        *value = c->time;
        return fmi2OK;
    }
    fmu_log(c, fmi2Error, "fmi2GetRealStatus: only fmi2LastSuccessfulTime is available");
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s;
    (void)value;
    fmu_log(inst(comp), fmi2Error, "fmi2GetIntegerStatus: no integer status is defined");
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Boolean *value) {
    fmu_instance *c = inst(comp);
    if (c && value && s == fmi2Terminated) {
        *value = fmi2False; /* the FMU never ends the simulation by itself */
        return fmi2OK;
    }
    fmu_log(c, fmi2Error, "fmi2GetBooleanStatus: only fmi2Terminated is available");
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component comp, const fmi2StatusKind s, fmi2String *value) {
    (void)s;
    (void)value;
    fmu_log(inst(comp), fmi2Error, "fmi2GetStringStatus: no asynchronous step is pending");
    return fmi2Discard;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    fmu_log(inst(comp), fmi2Error, "fmi2SetRealInputDerivatives: not supported (canInterpolateInputs=false)");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    fmu_log(inst(comp), fmi2Error, "fmi2GetRealOutputDerivatives: not supported (maxOutputDerivativeOrder=0)");
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component comp, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    fmu_log(inst(comp), fmi2Error, "fmi2GetDirectionalDerivative: not supported (providesDirectionalDerivative=false)");
    return fmi2Error;
}
