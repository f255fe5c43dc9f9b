"""Train TD3 on Gymnasium's Pendulum-v1 through libtfms3, then plot the learning curve.

    python bindings/python/examples/train_pendulum.py [--steps 15000] [--out runs/pendulum] [--overwrite]

Writes the run folder (config.json, progress.csv, eval.csv, search.jsonl,
checkpoint.tfms3) and curves.png next to it. About 30 s on one core. An existing run folder
is refused unless --overwrite is given.
"""

import argparse

import tfms3
import tfms3.gym
import tfms3.plot

p = argparse.ArgumentParser()
p.add_argument("--steps", type=int, default=15000)
p.add_argument("--out", default="runs/pendulum")
p.add_argument("--overwrite", action="store_true", help="replace an existing run in --out")
args = p.parse_args()

run = tfms3.gym.train("Pendulum-v1", variant="td3", steps=args.steps, seed=0, out=args.out, eval_every=2500,
                      overwrite=args.overwrite,
                      hidden_sizes=(64, 64), start_steps=1000, batch_size=128, lr_actor=1e-3, lr_critic=1e-3)
with run.agent as agent:
    print(f"eval return {run.evals[0][1]:.0f} -> {run.final_eval:.0f} after {agent.stats.env_steps} steps")
    print("action at the upright position:", agent.act([1.0, 0.0, 0.0]))  # deterministic policy
print("plot:", tfms3.plot.plot_runs([args.out], f"{args.out}/curves.png"))
