"""Plain PyTorch TD3 training loop in the CleanRL style (td3_continuous_action.py), written
for this benchmark: the baseline that tfms3's throughput is compared against.

Same work per env step as tfms3's `examples/td3_throughput.rs`: a cheap synthetic env
(obs 17, act 6), a numpy replay buffer, one TD3 iteration per step (batch 256, 256x256
networks, policy delay 2), one thread.

usage: python torch_td3.py [steps] [warmup]
"""
import sys
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

torch.set_num_threads(1)
torch.manual_seed(0)

OBS, ACT, BATCH = 17, 6, 256
GAMMA, TAU, POLICY_NOISE, NOISE_CLIP, DELAY, EXPL = 0.99, 0.005, 0.2, 0.5, 2, 0.1


class QNetwork(nn.Module):
    def __init__(self):
        super().__init__()
        self.fc1 = nn.Linear(OBS + ACT, 256)
        self.fc2 = nn.Linear(256, 256)
        self.fc3 = nn.Linear(256, 1)

    def forward(self, x, a):
        x = torch.cat([x, a], 1)
        return self.fc3(F.relu(self.fc2(F.relu(self.fc1(x)))))


class Actor(nn.Module):
    def __init__(self):
        super().__init__()
        self.fc1 = nn.Linear(OBS, 256)
        self.fc2 = nn.Linear(256, 256)
        self.fc_mu = nn.Linear(256, ACT)

    def forward(self, x):
        return torch.tanh(self.fc_mu(F.relu(self.fc2(F.relu(self.fc1(x))))))


class Synthetic:
    """The same synthetic dynamics as the Rust benchmark."""

    def reset(self, seed):
        self.t = 0
        self.x = np.sin((seed + np.arange(OBS)) * 0.37)
        return self.x.copy()

    def step(self, a):
        self.t += 1
        self.x = 0.9 * self.x + 0.1 * a[np.arange(OBS) % ACT]
        return self.x.copy(), float(a.sum() * 0.1), False, self.t >= 1000


def main():
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 2000
    warmup = int(sys.argv[2]) if len(sys.argv) > 2 else 300
    start = 256
    actor, actor_t = Actor(), Actor()
    qf1, qf2, qf1_t, qf2_t = QNetwork(), QNetwork(), QNetwork(), QNetwork()
    actor_t.load_state_dict(actor.state_dict())
    qf1_t.load_state_dict(qf1.state_dict())
    qf2_t.load_state_dict(qf2.state_dict())
    q_opt = torch.optim.Adam(list(qf1.parameters()) + list(qf2.parameters()), lr=3e-4)
    a_opt = torch.optim.Adam(actor.parameters(), lr=3e-4)
    cap = 1_000_000
    buf_o = np.zeros((cap, OBS), np.float32)
    buf_a = np.zeros((cap, ACT), np.float32)
    buf_r = np.zeros((cap, 1), np.float32)
    buf_n = np.zeros((cap, OBS), np.float32)
    buf_d = np.zeros((cap, 1), np.float32)
    rng = np.random.default_rng(0)
    env = Synthetic()
    obs = env.reset(0)
    size = 0
    total = start + warmup + steps
    t0 = c0 = None
    for step in range(total):
        if step == start + warmup:
            t0, c0 = time.perf_counter(), time.thread_time()
        if step < start:
            a = rng.uniform(-1, 1, ACT)
        else:
            with torch.no_grad():
                a = actor(torch.as_tensor(obs, dtype=torch.float32)[None])[0].numpy()
            a = np.clip(a + rng.normal(0, EXPL, ACT), -1, 1)
        nobs, r, term, trunc = env.step(a)
        buf_o[size], buf_a[size], buf_r[size], buf_n[size], buf_d[size] = obs, a, r, nobs, float(term)
        size += 1
        obs = env.reset(step) if (term or trunc) else nobs
        if step >= start:
            idx = rng.integers(0, size, BATCH)
            o, ac, rw, no, dn = (torch.from_numpy(b[idx]) for b in (buf_o, buf_a, buf_r, buf_n, buf_d))
            with torch.no_grad():
                noise = (torch.randn_like(ac) * POLICY_NOISE).clamp(-NOISE_CLIP, NOISE_CLIP)
                na = (actor_t(no) + noise).clamp(-1, 1)
                tq = torch.min(qf1_t(no, na), qf2_t(no, na))
                y = rw + (1 - dn) * GAMMA * tq
            q_loss = F.mse_loss(qf1(o, ac), y) + F.mse_loss(qf2(o, ac), y)
            q_opt.zero_grad()
            q_loss.backward()
            q_opt.step()
            if step % DELAY == 0:
                a_loss = -qf1(o, actor(o)).mean()
                a_opt.zero_grad()
                a_loss.backward()
                a_opt.step()
                with torch.no_grad():
                    for net, tgt in ((actor, actor_t), (qf1, qf1_t), (qf2, qf2_t)):
                        for p, tp in zip(net.parameters(), tgt.parameters()):
                            tp.data.copy_(TAU * p.data + (1 - TAU) * tp.data)
    dt, dc = time.perf_counter() - t0, time.thread_time() - c0
    print(f"torch steps={steps} wall_steps_per_s={steps / dt:.1f} cpu_steps_per_s={steps / dc:.1f} "
          f"cpu_ms_per_step={1e3 * dc / steps:.3f} cpu_gflops={0.42 * steps / dc:.1f}")


if __name__ == "__main__":
    main()
