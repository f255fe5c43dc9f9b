"""Project a paper-scale TFM-S3 run (1M training steps, 86 rounds) from a measured segment:
the run folder of a tfms3-mujoco run with rounds (progress.csv, search.jsonl), e.g.

    build/tfms3-mujoco --env HalfCheetah-v5 --variant tfms3 --surrogate pfn --steps 200000 --seed 0 \
        --eval-every 0 --search-envs 2 --set search_start=30000 --set search_period=10000 --out runs/projection/seg200k
    python3 bench/search_round/project.py runs/projection/seg200k

Training time is the wall time between the progress rows at 30k and the end minus the rounds
in between (TD3 updates run from start_steps = 25k); the random-action phase is timed apart.
"""
import csv, json, sys
d = sys.argv[1]
prog = list(csv.DictReader(open(f"{d}/progress.csv")))
rounds = [json.loads(l) for l in open(f"{d}/search.jsonl") if '"iterations"' in l]
wall = {int(r["env_step"]): float(r["wall_s"]) for r in prog}
steps = sorted(wall)
end = steps[-1]
w_end = wall[end]
w25 = wall[25000]; w30 = wall[30000]
rsum = sum(r["wall_s"] for r in rounds)
n = len(rounds)
# rounds happen at 30k..200k; training wall between 30k and the end excludes them
train_upd = (w_end - w30) - sum(r["wall_s"] for r in rounds if 30000 <= r["env_step"] < end)
r30 = [r for r in rounds if r["env_step"] == 30000]
upd_rate = (end - 30000) / train_upd
rand_rate = 25000 / w25
mean_round = rsum / n
print(f"segment: {end} training steps, {n} rounds, total wall {w_end:.0f} s")
print(f"  random-action phase (0-25k): {w25:.0f} s = {rand_rate:.0f} steps/s")
print(f"  TD3 updates (30k-{end//1000}k, rounds excluded): {train_upd:.0f} s = {upd_rate:.1f} steps/s")
print(f"  rounds: {rsum:.0f} s, mean {mean_round:.2f} s (min {min(r['wall_s'] for r in rounds):.2f}, max {max(r['wall_s'] for r in rounds):.2f});"
      f" rollouts {sum(r['time_s']['rollouts'] for r in rounds)/n:.2f} s, surrogate {sum(r['time_s']['surrogate'] for r in rounds)/n:.2f} s, basis {sum(r['time_s']['svd'] for r in rounds)/n:.3f} s per round")
T = 25000 / rand_rate + 975000 / upd_rate + 86 * mean_round
print(f"projection, 1M steps + 86 rounds: 25,000 / {rand_rate:.0f} + 975,000 / {upd_rate:.1f} + 86 x {mean_round:.2f} = "
      f"{25000/rand_rate:.0f} + {975000/upd_rate:.0f} + {86*mean_round:.0f} = {T:.0f} s = {T/3600:.2f} h")
