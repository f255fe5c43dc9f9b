#!/usr/bin/env python3
"""Record Gymnasium v5 reference trajectories for the C MuJoCo hosts (tests/c/test_gym_envs.c).

The golden files it writes live next to it (tests/golden/gym/*.txt).

Run by hand in the project venv (scripts/setup.sh creates it):

    .venv/bin/python tests/golden/gym/record.py [--steps 60] [--out tests/golden/gym]

For each of HalfCheetah-v5, Ant-v5 and Humanoid-v5 (gym.make, default arguments, so the
TimeLimit wrapper and no action clipping) it resets with a fixed seed, records the post-reset
qpos/qvel (the C side cannot reproduce numpy's PCG64 noise stream, so it starts from this
state), then steps with fixed pseudo-random actions drawn from U(-1.3 * high, 1.3 * high), so
about a quarter of the entries lie outside the action range (tests that nothing clips them),
and records obs, reward, terminated, truncated and a few info values per step. Stepping goes
on after termination (gymnasium allows it), so a falling Humanoid trajectory still gives all
steps.

File format (text, one record per line, first token is the tag, numbers in %.17g):
    # comments
    env <id> / gymnasium <version> / mujoco <version> / seed <n>
    dims <nq> <nv> <nu> <obs_dim> <steps>
    qpos <nq values>      post-reset state passed to set_state
    qvel <nv values>
    obs0 <obs_dim values> reset observation
    then per step:  act <nu values> / obs <obs_dim values> /
                    rew <reward> <terminated 0|1> <truncated 0|1> <x_velocity> <x_position>
"""
import argparse
import os

import gymnasium as gym
import mujoco
import numpy as np

TASKS = [("HalfCheetah-v5", 0), ("Ant-v5", 1), ("Humanoid-v5", 2)]


def fmt(values):
    return " ".join("%.17g" % float(v) for v in np.asarray(values, dtype=np.float64).ravel())


def record(env_id, seed, steps, out_dir):
    env = gym.make(env_id)
    obs0, _ = env.reset(seed=seed)
    u = env.unwrapped
    qpos, qvel = u.data.qpos.copy(), u.data.qvel.copy()
    high = env.action_space.high.astype(np.float64)
    rng = np.random.default_rng(1000 + seed)
    lines = [
        "# Gymnasium reference trajectory recorded by tests/golden/gym/record.py",
        "env %s" % env_id,
        "gymnasium %s" % gym.__version__,
        "mujoco %s" % mujoco.__version__,
        "seed %d" % seed,
        "dims %d %d %d %d %d" % (u.model.nq, u.model.nv, u.model.nu, obs0.shape[0], steps),
        "qpos " + fmt(qpos),
        "qvel " + fmt(qvel),
        "obs0 " + fmt(obs0),
    ]
    n_term = 0
    first_term = None
    for k in range(steps):
        a = rng.uniform(-1.3 * high, 1.3 * high)
        obs, rew, term, trunc, info = env.step(a)
        if term:
            n_term += 1
            first_term = k + 1 if first_term is None else first_term
        lines += [
            "act " + fmt(a),
            "obs " + fmt(obs),
            "rew %s %d %d %s %s" % (fmt([rew]), int(term), int(trunc), fmt([info["x_velocity"]]),
                                    fmt([info["x_position"]])),
        ]
    env.close()
    path = os.path.join(out_dir, env_id + ".txt")
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    print("%s: %s, %d bytes, terminated on %d steps (first at step %s)"
          % (env_id, path, os.path.getsize(path), n_term, first_term))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--out", default=os.path.dirname(os.path.abspath(__file__)))
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    for env_id, seed in TASKS:
        record(env_id, seed, args.steps, args.out)


if __name__ == "__main__":
    main()
