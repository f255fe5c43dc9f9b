/*
 * mjcf_loader.cc - see mjcf_loader.h. The one C++ file of the C hosts: a try/catch cannot be
 * written in C, and this is the only call into MuJoCo that throws (the simulation functions
 * are C and report through mju_user_error).
 */
#include "mjcf_loader.h"

#include <cstdio>
#include <exception>
#include <new>

namespace {
void describe(char *err, int err_len, const char *what) noexcept {
    if (err && err_len > 0) std::snprintf(err, static_cast<size_t>(err_len), "%s", what);
}
}  // namespace

extern "C" mjModel *gym_mjcf_load(const char *path, char *err, int err_len) {
    if (err && err_len > 0) err[0] = '\0';
    try {
        return mj_loadXML(path, nullptr, err, err_len);
    } catch (const std::bad_alloc &) {
        describe(err, err_len, "MuJoCo's XML loader ran out of memory (std::bad_alloc)");
    } catch (const std::exception &e) {
        char msg[512];
        std::snprintf(msg, sizeof msg, "MuJoCo's XML loader threw a C++ exception: %s", e.what());
        describe(err, err_len, msg);
    } catch (...) {
        describe(err, err_len, "MuJoCo's XML loader threw a C++ exception of unknown type");
    }
    return nullptr;
}
