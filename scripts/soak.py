#!/usr/bin/env python3
"""Soak test (issue 15, `make soak`): train through faults for a while, then check that nothing
was lost or corrupted.

    python scripts/soak.py [--seconds 1800] [--steps 30000] [--out runs/soak] [--seed 0]

What it does:
1. A reference run: one process trains `--steps` co-simulation steps on a deterministic point
   mass (TFM-S3 in stream mode with the shipped PFN, so that search rounds, candidate
   episodes and mid-round saves are all exercised), checkpointing every few episodes, with no
   fault. Its RSS is sampled at every checkpoint.
2. The soak run, the same training in another folder, with faults:
   - the process is killed with SIGKILL at random moments, and in some lives on purpose in
     the middle of a save (a timer thread kills the process a random fraction of a save's
     duration after the save starts);
   - NaN, inf and finite-but-huge (as f32) rewards and observations are injected before real
     steps; each must be refused with NonFiniteError (the real step then follows);
   - every new life resumes from the newest checkpoint that loads.
   Once `--seconds` of faults are spent the run finishes without faults. Steps 1-2 repeat
   with the next seed until then (cycles).
3. Checks, over every cycle: the soak run's final checkpoint is byte-identical to the reference's (nothing
   lost beyond the last checkpoint, no injected value stored), no temporary file is left,
   every injection was refused, and RSS is flat (the reference's last sample within 10 % of
   its sample at half the run, when the replay buffer is full; no life of a faulted run above
   the references' peak by more than 10 %).
Exit status 0 when every check holds; the figures go to OUT/summary.json (and are printed) for
bench/RESULTS.md.

Why the plant is reset from the host's own episode counter, encoded in the checkpoint's file
name: a resumed life must replay exactly the episodes after the checkpoint, and a counter kept
in a second file could disagree with the checkpoint after a kill between the two writes.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bindings" / "python"))

CONFIG = dict(variant="tfms3", surrogate="pfn", search_mode="stream", hidden_sizes=(32, 32), start_steps=500,
              batch_size=32, buffer_size=5000, search_start=2000, search_period=3000, grad_window=8,
              subspace_rank=3, context_size=3, inner_iters=2, candidates=16, trust_radius=0.5, sample_sigma=0.3)
HORIZON = 40
SAVE_EVERY_EPISODES = 5
BAD_VALUES = [float("nan"), float("inf"), -float("inf"), 1e300, -1e39, 3.5e38]


class PointMass:
    """1-D point mass x' = x + 0.1 a, reward -x^2, 40-step episodes; episode e starts from a
    state drawn with seed e, so any episode can be replayed."""

    def reset(self, seed: int) -> np.ndarray:
        self.x = float(np.random.default_rng(seed).uniform(-1.0, 1.0))
        self.t = 0
        return np.array([self.x])

    def step(self, a: np.ndarray):
        self.x += 0.1 * float(a[0])
        self.t += 1
        return np.array([self.x]), -self.x * self.x, False, self.t >= HORIZON


def rss_kb() -> int:
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def checkpoints(d: Path):
    """(episode, path) of the checkpoints in d, newest first."""
    out = []
    for p in d.glob("ckpt-*.tfms3"):
        try:
            out.append((int(p.stem.split("-")[1]), p))
        except ValueError:
            pass
    return sorted(out, reverse=True)


def child(a: argparse.Namespace) -> int:
    import tfms3

    d = Path(a.dir)
    d.mkdir(parents=True, exist_ok=True)
    events = open(d / "events.log", "a", buffering=1)
    agent, episode = None, 0
    for e, p in checkpoints(d):
        try:
            agent, episode = tfms3.Agent.load(p), e
            break
        except tfms3.Error as err:  # a checkpoint torn by a kill is refused, the previous one used
            events.write(f"refused {p.name}: {type(err).__name__}\n")
    if agent is None:
        agent = tfms3.Agent(1, 1, -1.0, 1.0, seed=a.seed, **CONFIG)
    events.write(f"life pid {os.getpid()} from episode {episode} env_steps {agent.stats.env_steps}\n")
    rng = random.Random(f"{a.seed}-{os.getpid()}")  # faults differ per life, training does not
    plant, saves = PointMass(), 0

    def inject(obs, r, term, trunc):
        bad = rng.choice(BAD_VALUES)
        where = rng.choice(["reward", "obs"])
        try:
            if where == "reward":
                agent.step(obs, bad, term, trunc)
            else:
                agent.step(np.array([bad]), r, term, trunc)
        except tfms3.NonFiniteError:
            events.write("refused injection\n")
            return
        events.write(f"ACCEPTED injection {where}={bad}\n")

    while agent.stats.env_steps < a.steps:
        obs = plant.reset(episode)
        act, info = agent.step(obs)
        while True:
            obs, r, term, trunc = plant.step(act)
            if a.inject > 0 and rng.random() < a.inject:
                inject(obs, r, term, trunc)
            act, info = agent.step(obs, r, term, trunc)
            if info.episode_done:
                break
        episode += 1
        if episode % SAVE_EVERY_EPISODES == 0 or agent.stats.env_steps >= a.steps:
            saves += 1
            path = d / f"ckpt-{episode}.tfms3"
            if a.die_in_save and saves == a.die_in_save:
                # Killed a random moment into this save (a save of this size takes about 2 ms).
                threading.Timer(rng.uniform(0.0, 0.004), os.kill, (os.getpid(), signal.SIGKILL)).start()
            agent.save(path)
            for _, old in checkpoints(d)[2:]:
                old.unlink()
            events.write(f"saved {path.name} env_steps {agent.stats.env_steps} rss_kb {rss_kb()}\n")
    agent.save(d / "final.tfms3")
    events.write(f"done env_steps {agent.stats.env_steps} rounds {agent.stats.search_rounds}\n")
    return 0


def run_child(d: Path, a: argparse.Namespace, inject: float = 0.0, die_in_save: int = 0) -> subprocess.Popen:
    cmd = [sys.executable, __file__, "child", "--dir", str(d), "--steps", str(a.steps), "--seed", str(a.seed),
           "--inject", str(inject), "--die-in-save", str(die_in_save)]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL)


def parse_events(d: Path):
    lines = (d / "events.log").read_text().splitlines() if (d / "events.log").exists() else []
    return {
        "lives": sum(l.startswith("life ") for l in lines),
        "refused_injections": sum(l == "refused injection" for l in lines),
        "accepted_injections": sum(l.startswith("ACCEPTED") for l in lines),
        "refused_checkpoints": sum(l.startswith("refused ckpt") for l in lines),
        "rss_kb": [(int(l.split()[3]), int(l.split()[5])) for l in lines if l.startswith("saved ")],
        "lines": lines,
    }


def cycle(a: argparse.Namespace, out: Path, seed: int, deadline: float, rnd: random.Random) -> dict:
    """One reference run and one faulted run of the same training (seed `seed`)."""
    ref, soak = out / f"ref-{seed}", out / f"soak-{seed}"
    for d in (ref, soak):
        if d.exists():
            for p in d.iterdir():
                p.unlink()
    b = argparse.Namespace(**{**vars(a), "seed": seed})
    if run_child(ref, b).wait() != 0:
        raise SystemExit(f"soak: the reference run of seed {seed} failed")
    kills = kills_in_save = 0
    while True:
        faulty = time.time() < deadline
        die = rnd.randint(1, 3) if faulty and rnd.random() < 0.3 else 0
        p = run_child(soak, b, inject=0.01 if faulty else 0.0, die_in_save=die)
        try:
            rc = p.wait(timeout=rnd.uniform(0.3, 3.0) if faulty and not die else None)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            kills += 1
            continue
        if rc == -signal.SIGKILL and die:
            kills_in_save += 1
            continue
        if rc != 0:
            raise SystemExit(f"soak: a life of seed {seed} exited with {rc}")
        if (soak / "final.tfms3").exists():
            break
    ev_ref, ev = parse_events(ref), parse_events(soak)
    rss = [r for _, r in ev_ref["rss_kb"]]
    return {
        "seed": seed,
        "kills_at_random": kills,
        "kills_timed_into_a_save": kills_in_save,
        "lives": ev["lives"],
        "torn_checkpoints_refused": ev["refused_checkpoints"],
        "injections_refused": ev["refused_injections"],
        "injections_accepted": ev["accepted_injections"],
        "identical": (ref / "final.tfms3").read_bytes() == (soak / "final.tfms3").read_bytes(),
        "leftover_temp_files": sorted(p.name for p in soak.iterdir() if "tmp" in p.name),
        # From the middle of the run (replay buffer full) to its end, in one process.
        "reference_rss_growth": rss[-1] / rss[len(rss) // 2] - 1.0 if len(rss) >= 4 else 0.0,
        "reference_rss_peak_kb": max(rss, default=0),
        "soak_rss_peak_kb": max((r for _, r in ev["rss_kb"]), default=0),
    }


def parent(a: argparse.Namespace) -> int:
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rnd = random.Random(a.seed)
    t0 = time.time()
    deadline = t0 + a.seconds
    cycles = []
    # Cycles of (reference, faulted) runs with new seeds until the fault time is spent: every
    # cycle checks the whole promise, and many short runs kill more lives than one long run.
    while time.time() < deadline or not cycles:
        c = cycle(a, out, a.seed + len(cycles), deadline, rnd)
        cycles.append(c)
        print(f"soak: seed {c['seed']}: {c['kills_at_random']} kills, {c['kills_timed_into_a_save']} in saves, "
              f"{c['injections_refused']} injections refused, identical {c['identical']} "
              f"({time.time() - t0:.0f} s)", flush=True)
    tot = lambda k: sum(c[k] for c in cycles)
    summary = {
        "steps_per_run": a.steps,
        "fault_seconds": a.seconds,
        "wall_seconds": round(time.time() - t0, 1),
        "cycles": len(cycles),
        "kills_at_random": tot("kills_at_random"),
        "kills_timed_into_a_save": tot("kills_timed_into_a_save"),
        "lives": tot("lives"),
        "torn_checkpoints_refused": tot("torn_checkpoints_refused"),
        "injections_refused": tot("injections_refused"),
        "injections_accepted": tot("injections_accepted"),
        "runs_identical": sum(c["identical"] for c in cycles),
        "leftover_temp_files": [f for c in cycles for f in c["leftover_temp_files"]],
        "max_reference_rss_growth": round(max(abs(c["reference_rss_growth"]) for c in cycles), 4),
        "reference_rss_peak_kb": max(c["reference_rss_peak_kb"] for c in cycles),
        "soak_rss_peak_kb": max(c["soak_rss_peak_kb"] for c in cycles),
    }
    checks = {
        "every faulted run byte-identical to its uninterrupted run": summary["runs_identical"] == len(cycles),
        "no temporary file left": not summary["leftover_temp_files"],
        "every injection refused": summary["injections_accepted"] == 0 and summary["injections_refused"] > 0,
        "lives were killed": summary["kills_at_random"] + summary["kills_timed_into_a_save"] > 0,
        "reference RSS flat (within 10 %)": summary["max_reference_rss_growth"] <= 0.10,
        "no life above the references' RSS peak by 10 %": summary["soak_rss_peak_kb"] <= 1.10 * summary["reference_rss_peak_kb"],
    }
    summary["checks"] = checks
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary, indent=1))
    ok = all(checks.values())
    print("soak: " + ("all checks hold" if ok else "FAILED: " + ", ".join(k for k, v in checks.items() if not v)))
    return 0 if ok else 1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mode", nargs="?", default="parent", choices=["parent", "child"], help=argparse.SUPPRESS)
    ap.add_argument("--seconds", type=float, default=1800.0, help="length of the fault phase (default 1800)")
    ap.add_argument("--steps", type=int, default=30_000, help="training steps of each run (default 30000)")
    ap.add_argument("--out", default=str(ROOT / "runs" / "soak"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dir", help=argparse.SUPPRESS)
    ap.add_argument("--inject", type=float, default=0.0, help=argparse.SUPPRESS)
    ap.add_argument("--die-in-save", type=int, default=0, help=argparse.SUPPRESS)
    a = ap.parse_args()
    return child(a) if a.mode == "child" else parent(a)


if __name__ == "__main__":
    sys.exit(main())
