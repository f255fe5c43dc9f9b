/*
 * fmu_common.h: the FMI 2.0 Co-Simulation machinery shared by the tfms3 FMUs.
 *
 * fmu_common.c implements all 34 fmi2 functions once, over the variable table that
 * fmu/gen_fmu.py generates into fmu_model.h (FMU_VARS, indexed by value reference). A model
 * (controller.c, plant.c) provides the hooks declared at the end of this header.
 *
 * Values are stored by value reference: r[vr] for Real, i[vr] for Integer and Boolean,
 * s[vr] for String (heap copies). The instance follows FMI 2.0's state machine:
 * instantiated -> initialization mode -> step mode -> terminated, with fmi2Reset back to
 * instantiated; a failed call puts it into the error state.
 */
#ifndef TFMS3_FMU_COMMON_H
#define TFMS3_FMU_COMMON_H

#include <stddef.h>

#include "fmi2Functions.h"

typedef enum { FMU_REAL, FMU_INTEGER, FMU_BOOLEAN, FMU_STRING } fmu_type;
typedef enum { FMU_PARAMETER, FMU_INPUT, FMU_OUTPUT } fmu_causality;

/** One ScalarVariable: its value reference is its index in FMU_VARS. */
typedef struct fmu_var {
    const char *name;
    fmu_type type;
    fmu_causality causality;
    double start_real;
    int start_int;
    const char *start_string;
} fmu_var;

#include "fmu_model.h"

typedef enum {
    FMU_ST_INSTANTIATED,
    FMU_ST_INIT,
    FMU_ST_STEP,
    FMU_ST_TERMINATED,
    FMU_ST_ERROR
} fmu_phase;

typedef struct fmu_instance {
    char *name;
    fmi2CallbackFunctions cb;
    int logging_on;
    char *resource_dir; /* local path of resources/ (no trailing slash), "" if unknown */
    fmu_phase phase;
    double time;
    double r[FMU_NUM_VARS];
    int i[FMU_NUM_VARS];
    char *s[FMU_NUM_VARS];
    void *model; /* owned by the model hooks */
    int init_outputs_stale; /* in initialization mode: a variable was set since the outputs were computed */
} fmu_instance;

/** Logs through the host's logger (errors and warnings always, info only with debug logging). */
void fmu_log(fmu_instance *c, fmi2Status status, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

/** Joins the resources folder and a relative path into buf; 0 on success. */
int fmu_resource_path(const fmu_instance *c, const char *rel, char *buf, size_t len);

/* ---- model hooks ------------------------------------------------------------------ */

/** Called by fmi2ExitInitializationMode: validate parameters, create the model, set the
 *  initial outputs. Return fmi2OK, or fmi2Error after logging why. */
fmi2Status model_init(fmu_instance *c);
/** Called by a getter that reads an output in initialization mode, when a variable was set
 *  since the last call (or on the first): set the outputs to the initial values
 *  fmi2ExitInitializationMode will give them, so that a master reads them before it exits
 *  initialization (FMI 2.0: outputs with initial="calculated" are computed from the parameters
 *  and inputs set so far). c->model is NULL before and after. fmi2Error after logging why. */
fmi2Status model_initial_outputs(fmu_instance *c);
/** One communication step [t, t + h]. */
fmi2Status model_step(fmu_instance *c, double t, double h);
/** fmi2Terminate (e.g. save the agent). */
fmi2Status model_terminate(fmu_instance *c);
/** Free everything in c->model (also called by fmi2Reset); c->model = NULL afterwards. */
void model_free(fmu_instance *c);
/** Serialize the model's state into a malloc'ed buffer (fmi2GetFMUstate). fmi2Error if unsupported. */
fmi2Status model_get_state(fmu_instance *c, unsigned char **buf, size_t *len);
/** Validate the model part of a deserialized state (fmi2DeSerializeFMUstate) as thoroughly as a
 *  checkpoint is validated: every field, its consistency with `phase` (the instance phase the
 *  state restores) and with this FMU (dimensions), and its size. fmi2Error after logging why. */
fmi2Status model_check_state(fmu_instance *c, fmu_phase phase, const unsigned char *buf, size_t len);
/** Restore a state from model_get_state, taken in instance phase `phase`. fmi2Error if
 *  unsupported or corrupt (the instance is then unchanged). */
fmi2Status model_set_state(fmu_instance *c, fmu_phase phase, const unsigned char *buf, size_t len);

#endif
