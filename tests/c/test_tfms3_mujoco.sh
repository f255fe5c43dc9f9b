#!/usr/bin/env bash
# Smoke test of build/tfms3-mujoco (examples_c/tfms3_mujoco.c) on HalfCheetah-v5 with TD3:
#  1. a 3000-step run writes config.json, progress.csv (3 episodes), eval.csv (evals at 0, 1000, 2000, 3000)
#     and a checkpoint;
#  2. a run stopped at 2000 steps (an episode boundary) and resumed to 3000 gives the same
#     progress.csv/eval.csv rows (wall time excluded) as the uninterrupted run;
#  3. search_mode = stream runs its rounds on the training stream (config.json, search.jsonl,
#     eval.csv's total_env_steps, progress.csv with training episodes only);
#  4. bad arguments fail with a message and a non-zero status.
# usage: test_tfms3_mujoco.sh BIN ASSETS_DIR
set -euo pipefail
BIN="$1"; ASSETS="$2"
TMP="$(mktemp -d)"; trap 'rm -rf "$TMP"' EXIT
pass=0; fail=0
check() { if eval "$2"; then pass=$((pass+1)); else fail=$((fail+1)); echo "FAIL: $1"; fi; }
COMMON=(--env HalfCheetah-v5 --variant td3 --seed 7 --assets "$ASSETS" --eval-every 1000 --eval-episodes 1
        --set start_steps=500 --set batch_size=32 --set hidden_sizes=32,32 --quiet)

"$BIN" "${COMMON[@]}" --steps 3000 --out "$TMP/full"
check "files written" '[ -s "$TMP/full/config.json" ] && [ -s "$TMP/full/checkpoint.tfms3" ]'
check "config.json names the env" 'grep -q "\"env\": \"HalfCheetah-v5\"" "$TMP/full/config.json"'
check "3 episodes in progress.csv" '[ "$(tail -n +2 "$TMP/full/progress.csv" | wc -l)" -eq 3 ]'
check "progress.csv header" '[ "$(head -1 "$TMP/full/progress.csv")" = "env_step,episode,return,length,wall_s" ]'
check "evals at 0,1000,2000,3000" '[ "$(tail -n +2 "$TMP/full/eval.csv" | cut -d, -f1 | tr "\n" " ")" = "0 1000 2000 3000 " ]'

"$BIN" "${COMMON[@]}" --steps 2000 --out "$TMP/part"
"$BIN" "${COMMON[@]}" --steps 3000 --out "$TMP/part" --resume 2> "$TMP/resume.log"
check "resume message" 'grep -q "resumed from" "$TMP/resume.log"'
check "resumed progress equals uninterrupted" 'diff <(cut -d, -f1-4 "$TMP/full/progress.csv") <(cut -d, -f1-4 "$TMP/part/progress.csv") >/dev/null'
check "resumed eval equals uninterrupted" 'diff "$TMP/full/eval.csv" "$TMP/part/eval.csv" >/dev/null'

# Streaming search: rounds on the training stream itself (no second env instance).
STREAM=(--env HalfCheetah-v5 --variant tfms3 --surrogate gp --seed 7 --assets "$ASSETS" --eval-every 1500
        --eval-episodes 1 --set start_steps=500 --set batch_size=32 --set hidden_sizes=32,32 --quiet
        --set search_mode=stream --set search_start=1500 --set search_period=1000 --set grad_window=16
        --set context_size=3 --set inner_iters=2 --set candidates=16)
"$BIN" "${STREAM[@]}" --steps 3000 --out "$TMP/stream"
check "stream: config.json records the mode" 'grep -q "\"search_mode\": \"stream\"" "$TMP/stream/config.json"'
check "stream: one round, at the episode end after 1500" '[ "$(grep -c "\"search_mode\":\"stream\"" "$TMP/stream/search.jsonl")" -eq 1 ] && grep -q "^{\"env_step\":2000," "$TMP/stream/search.jsonl"'
check "stream: 5 candidate episodes of 1000 steps counted in total_env_steps" '[ "$(tail -1 "$TMP/stream/eval.csv" | cut -d, -f4)" = "8000" ]'
check "stream: progress.csv lists training episodes only" '[ "$(tail -n +2 "$TMP/stream/progress.csv" | wc -l)" -eq 3 ]'

check "unknown env rejected" '! "$BIN" --env Nope-v0 --steps 10 --seed 1 --out "$TMP/x" --assets "$ASSETS" 2>/dev/null'
check "bad --set rejected" '! "$BIN" --env HalfCheetah-v5 --steps 10 --seed 1 --out "$TMP/y" --assets "$ASSETS" --set no_such_key=1 2>/dev/null'
check "missing --steps rejected" '! "$BIN" --env HalfCheetah-v5 --seed 1 --out "$TMP/z" 2>/dev/null'
echo "$pass passed, $fail failed"
[ "$fail" -eq 0 ]
