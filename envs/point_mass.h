/* A 1-D point mass that must reach x = 0: the C test environment with a known optimum.
 *
 * state x, obs [x], action a in [-1, 1], x' = clamp(x + 0.1 a, -2, 2), reward -x'^2,
 * truncation after 50 steps, x0 ~ U(-1, 1) from the reset seed. The optimal policy moves
 * toward 0 at full speed: a* = clamp(-x / 0.1, -1, 1). */
#ifndef POINT_MASS_H
#define POINT_MASS_H
#include <math.h>
#include <stdbool.h>
#include <stdint.h>
#include <string.h>
#include "tfms3.h"

typedef struct point_mass {
    double x;
    int t;
    int fail_step_at;   /* >0: step callback fails at this step count (test) */
    int fail_reset;     /* !=0: reset fails */
    int nan_at;         /* >0: step returns NaN observation at this step count */
    long total_steps;
} point_mass;

static inline double pm_u01(uint64_t *s) {
    *s += 0x9E3779B97F4A7C15ull;
    uint64_t z = *s;
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    z ^= z >> 31;
    return (double)(z >> 11) / 9007199254740992.0;
}

static inline int pm_reset(void *user, uint64_t seed, double *obs) {
    point_mass *p = (point_mass *)user;
    if (p->fail_reset) return -7;
    uint64_t s = seed;
    p->x = 2.0 * pm_u01(&s) - 1.0;
    p->t = 0;
    obs[0] = p->x;
    return 0;
}

static inline int pm_step(void *user, const double *a, double *obs, double *r, bool *term, bool *trunc) {
    point_mass *p = (point_mass *)user;
    p->t++;
    p->total_steps++;
    if (p->fail_step_at > 0 && p->total_steps == p->fail_step_at) return 3;
    double u = a[0] < -1 ? -1 : (a[0] > 1 ? 1 : a[0]);
    p->x += 0.1 * u;
    if (p->x > 2) p->x = 2;
    if (p->x < -2) p->x = -2;
    obs[0] = (p->nan_at > 0 && p->total_steps == p->nan_at) ? NAN : p->x;
    *r = -p->x * p->x;
    *term = false;
    *trunc = p->t >= 50;
    return 0;
}

static const double PM_LOW[1] = {-1.0}, PM_HIGH[1] = {1.0};

static inline tfms3_env pm_env(point_mass *p) {
    tfms3_env e;
    e.user = p;
    e.obs_dim = 1;
    e.act_dim = 1;
    e.act_low = PM_LOW;
    e.act_high = PM_HIGH;
    e.reset = pm_reset;
    e.step = pm_step;
    return e;
}

/* Return of the optimal policy from the reset seed. */
static inline double pm_optimal_return(uint64_t seed) {
    point_mass p;
    memset(&p, 0, sizeof p);
    double obs[1], r, ret = 0, a[1];
    bool te, tr;
    pm_reset(&p, seed, obs);
    do {
        double u = -p.x / 0.1;
        a[0] = u < -1 ? -1 : (u > 1 ? 1 : u);
        pm_step(&p, a, obs, &r, &te, &tr);
        ret += r;
    } while (!te && !tr);
    return ret;
}
#endif
