/*
 * mjcf_loader.h - MuJoCo's XML loader behind a C boundary that no C++ exception crosses.
 *
 * mj_loadXML is C++ inside (tinyxml2, std::vector, std::string). Errors it expects come back
 * in its error buffer, but an allocation failure (std::bad_alloc: an MJCF that needs more
 * memory than the process may have) or another C++ exception unwinds out of it. Through the C
 * callers (gym_env_new, a plant FMU's fmi2ExitInitializationMode, Python's ctypes) nothing
 * catches it and the process aborts. gym_mjcf_load catches everything and reports it as an
 * error message, so a plant FMU returns fmi2Error instead of ending its host.
 */
#ifndef TFMS3_MJCF_LOADER_H
#define TFMS3_MJCF_LOADER_H

#include <mujoco/mujoco.h>

#ifdef __cplusplus
extern "C" {
#endif

/** mj_loadXML(path, NULL, err, err_len), except that a C++ exception thrown inside it returns
 *  NULL with its description in err (err_len > 0) instead of propagating. */
mjModel *gym_mjcf_load(const char *path, char *err, int err_len);

#ifdef __cplusplus
}
#endif

#endif /* TFMS3_MJCF_LOADER_H */
