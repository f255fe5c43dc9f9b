"""PyTorch TD3 baseline on Gymnasium's HalfCheetah-v5 (CleanRL-style, written for this
benchmark), with the same hyperparameters, budget, evaluation protocol and output files
(eval.csv) as `build/tfms3-mujoco --variant td3`.

usage: python torch_td3_gym.py --steps 100000 --seed 0 --out DIR [--eval-every 5000] [--eval-episodes 10]
"""
import argparse
import os
import time

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F


class QNetwork(nn.Module):
    def __init__(self, o, a):
        super().__init__()
        self.fc1, self.fc2, self.fc3 = nn.Linear(o + a, 256), nn.Linear(256, 256), nn.Linear(256, 1)

    def forward(self, x, a):
        return self.fc3(F.relu(self.fc2(F.relu(self.fc1(torch.cat([x, a], 1))))))


class Actor(nn.Module):
    def __init__(self, o, a, low, high):
        super().__init__()
        self.fc1, self.fc2, self.fc_mu = nn.Linear(o, 256), nn.Linear(256, 256), nn.Linear(256, a)
        self.register_buffer("scale", torch.tensor((high - low) / 2, dtype=torch.float32))
        self.register_buffer("bias", torch.tensor((high + low) / 2, dtype=torch.float32))

    def forward(self, x):
        return torch.tanh(self.fc_mu(F.relu(self.fc2(F.relu(self.fc1(x)))))) * self.scale + self.bias


def evaluate(actor, seed, episodes):
    env = gym.make("HalfCheetah-v5")
    rets = []
    for e in range(episodes):
        obs, _ = env.reset(seed=seed + e)
        done, ret = False, 0.0
        while not done:
            with torch.no_grad():
                a = actor(torch.as_tensor(obs, dtype=torch.float32)[None])[0].numpy()
            obs, r, term, trunc, _ = env.step(a)
            ret += r
            done = term or trunc
        rets.append(ret)
    return float(np.mean(rets)), float(np.std(rets))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True)
    p.add_argument("--eval-every", type=int, default=5000)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--start-steps", type=int, default=25_000)
    args = p.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    os.makedirs(args.out, exist_ok=True)
    env = gym.make("HalfCheetah-v5")
    od, ad = env.observation_space.shape[0], env.action_space.shape[0]
    low, high = env.action_space.low.astype(np.float64), env.action_space.high.astype(np.float64)
    scale = (high - low) / 2
    actor, actor_t = Actor(od, ad, low, high), Actor(od, ad, low, high)
    qf1, qf2, qf1_t, qf2_t = QNetwork(od, ad), QNetwork(od, ad), QNetwork(od, ad), QNetwork(od, ad)
    for src, dst in ((actor, actor_t), (qf1, qf1_t), (qf2, qf2_t)):
        dst.load_state_dict(src.state_dict())
    q_opt = torch.optim.Adam(list(qf1.parameters()) + list(qf2.parameters()), lr=3e-4)
    a_opt = torch.optim.Adam(actor.parameters(), lr=3e-4)
    n = args.steps
    B = {k: np.zeros((n, d), np.float32) for k, d in (("o", od), ("a", ad), ("r", 1), ("n", od), ("d", 1))}
    obs, _ = env.reset(seed=args.seed)
    ep = 0
    t0 = time.time()
    evalf = open(os.path.join(args.out, "eval.csv"), "w")
    evalf.write("env_step,eval_mean,eval_std,total_env_steps\n")
    m, s = evaluate(actor, args.seed + 100, args.eval_episodes)
    evalf.write(f"0,{m},{s},0\n")
    for t in range(n):
        if t < args.start_steps:
            a = rng.uniform(low, high)
        else:
            with torch.no_grad():
                a = actor(torch.as_tensor(obs, dtype=torch.float32)[None])[0].numpy()
            a = np.clip(a + rng.normal(0, 0.1 * scale), low, high)
        nobs, r, term, trunc, _ = env.step(a)
        B["o"][t], B["a"][t], B["r"][t], B["n"][t], B["d"][t] = obs, a, r, nobs, float(term)
        obs = nobs
        if term or trunc:
            ep += 1
            obs, _ = env.reset(seed=args.seed + 1000003 * ep)
        if t >= args.start_steps:
            idx = rng.integers(0, t + 1, 256)
            o, ac, rw, no, dn = (torch.from_numpy(B[k][idx]) for k in "oarnd")
            with torch.no_grad():
                sc = torch.as_tensor(scale, dtype=torch.float32)
                noise = (torch.randn_like(ac) * 0.2 * sc).clamp(-0.5 * sc, 0.5 * sc)
                na = torch.max(torch.min(actor_t(no) + noise, torch.as_tensor(high, dtype=torch.float32)),
                               torch.as_tensor(low, dtype=torch.float32))
                y = rw + (1 - dn) * 0.99 * torch.min(qf1_t(no, na), qf2_t(no, na))
            q_loss = F.mse_loss(qf1(o, ac), y) + F.mse_loss(qf2(o, ac), y)
            q_opt.zero_grad()
            q_loss.backward()
            q_opt.step()
            if t % 2 == 0:
                a_loss = -qf1(o, actor(o)).mean()
                a_opt.zero_grad()
                a_loss.backward()
                a_opt.step()
                with torch.no_grad():
                    for net, tgt in ((actor, actor_t), (qf1, qf1_t), (qf2, qf2_t)):
                        for p_, tp in zip(net.parameters(), tgt.parameters()):
                            tp.data.copy_(0.005 * p_.data + 0.995 * tp.data)
        if (t + 1) % args.eval_every == 0:
            m, s = evaluate(actor, args.seed + 100, args.eval_episodes)
            evalf.write(f"{t + 1},{m},{s},{t + 1}\n")
            evalf.flush()
            print(f"torch td3 step {t + 1}: eval {m:.1f} +- {s:.1f}  {time.time() - t0:.0f} s", flush=True)
    with open(os.path.join(args.out, "wall_s.txt"), "w") as f:
        f.write(f"{time.time() - t0:.1f}\n")


if __name__ == "__main__":
    main()
