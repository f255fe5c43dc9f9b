#!/usr/bin/env bash
# Smoke test of build/tfms3-mujoco (examples_c/tfms3_mujoco.c) on HalfCheetah-v5 with TD3:
#  1. a 3000-step run writes config.json, progress.csv (3 episodes), eval.csv (evals at 0, 1000, 2000, 3000)
#     and a checkpoint;
#  2. a run stopped at 2000 steps (an episode boundary) and resumed to 3000 gives the same
#     progress.csv/eval.csv rows (wall time excluded) as the uninterrupted run;
#  3. search_mode = stream runs its rounds on the training stream (config.json, search.jsonl,
#     eval.csv's total_env_steps, progress.csv with training episodes only);
#  4. bad arguments fail with a message and a non-zero status;
#  5. the command line: --help (every option, the defaults), --version, unknown options and
#     missing values (exit 2, one line naming --help), an existing non-empty --out refused
#     unless --resume or --force is given;
#  6. --search-envs: rounds (held-out check and pool diagnostic included) rolled out on 3 env
#     instances at once give the same search.jsonl (timings aside), eval.csv and checkpoint as
#     on one.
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
check "repeated --set all applied" 'grep -q "\"batch_size\": 32" "$TMP/full/config.json" && grep -q "\"start_steps\": 500" "$TMP/full/config.json"'
check "config.json names the env" 'grep -q "\"env\": \"HalfCheetah-v5\"" "$TMP/full/config.json"'
check "3 episodes in progress.csv" '[ "$(tail -n +2 "$TMP/full/progress.csv" | wc -l)" -eq 3 ]'
check "progress.csv header" '[ "$(head -1 "$TMP/full/progress.csv")" = "env_step,episode,return,length,wall_s" ]'
check "evals at 0,1000,2000,3000" '[ "$(tail -n +2 "$TMP/full/eval.csv" | cut -d, -f1 | tr "\n" " ")" = "0 1000 2000 3000 " ]'

"$BIN" "${COMMON[@]}" --steps 2000 --out "$TMP/part"
rc=0; "$BIN" "${COMMON[@]}" --steps 3000 --out "$TMP/part" --resume 2> "$TMP/resume.log" || rc=$?
check "--resume accepted on an existing --out" '[ "$rc" -eq 0 ]'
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
# A run killed after a round but before its next checkpoint logged a round that the resumed
# run repeats: --resume drops it (here a fake round 2 behind the checkpoint's 1 round).
cp -r "$TMP/stream" "$TMP/stream2"
echo '{"env_step":2500,"variant":"tfms3","round":2,"iterations":[]}' >> "$TMP/stream2/search.jsonl"
check "--resume drops search.jsonl rounds after the checkpoint" '"$BIN" "${STREAM[@]}" --steps 3000 --out "$TMP/stream2" --resume 2>/dev/null && [ "$(wc -l < "$TMP/stream2/search.jsonl")" -eq 1 ] && grep -q "\"round\":1" "$TMP/stream2/search.jsonl"'
# Measurement-only lines (probe rounds, round designs) number their rounds on their own: they go
# by env step (kept: one at 2900 numbered 5; dropped: one at 3500, past the checkpoint's 3000).
cp -r "$TMP/stream" "$TMP/stream3"
echo '{"env_step":2900,"round":5,"iterations":[],"measure":{"kind":"probe","applied":false}}' >> "$TMP/stream3/search.jsonl"
echo '{"env_step":3500,"round":1,"iterations":[],"measure":{"kind":"design","step":3500,"design":1}}' >> "$TMP/stream3/search.jsonl"
check "--resume keeps measurement lines up to the checkpoint's step and drops those after it" '"$BIN" "${STREAM[@]}" --steps 3000 --out "$TMP/stream3" --resume 2>/dev/null && [ "$(wc -l < "$TMP/stream3/search.jsonl")" -eq 2 ] && grep -q "^{\"env_step\":2900," "$TMP/stream3/search.jsonl" && ! grep -q "\"env_step\":3500" "$TMP/stream3/search.jsonl"'

check "unknown env rejected" '! "$BIN" --env Nope-v0 --steps 10 --seed 1 --out "$TMP/x" --assets "$ASSETS" 2>/dev/null'
check "bad --set rejected" '! "$BIN" --env HalfCheetah-v5 --steps 10 --seed 1 --out "$TMP/y" --assets "$ASSETS" --set no_such_key=1 2>/dev/null'
check "missing --steps rejected" '! "$BIN" --env HalfCheetah-v5 --seed 1 --out "$TMP/z" 2>/dev/null'

# The command line.
rc=0; "$BIN" --help > "$TMP/help.txt" || rc=$?
check "--help exits 0" '[ "$rc" -eq 0 ]'
for o in --env --steps --seed --out --variant --surrogate --device --set --eval-every --eval-episodes \
         --checkpoint-every --resume --force --assets --margin-compat --quiet --help --version; do
    check "--help lists $o" 'grep -q -- "^ *\(-h, \)\?$o\b" "$TMP/help.txt"'
done
check "--help lists the envs" 'grep -q "HalfCheetah-v5" "$TMP/help.txt" && grep -q "Ant-v5" "$TMP/help.txt" && grep -q "Humanoid-v5" "$TMP/help.txt"'
check "--help gives the defaults" 'grep -q -- "--variant .*default: td3" "$TMP/help.txt" && grep -q -- "--eval-every .*default: 10000" "$TMP/help.txt" && grep -q -- "--eval-episodes .*default: 10)" "$TMP/help.txt" && grep -A1 -- "--checkpoint-every" "$TMP/help.txt" | grep -q "default: 50000" && grep -q "TFMS3_ASSETS" "$TMP/help.txt"'
check "-h is --help" '"$BIN" -h | cmp -s - "$TMP/help.txt"'
rc=0; "$BIN" --version > "$TMP/version.txt" || rc=$?
check "--version exits 0" '[ "$rc" -eq 0 ]'
check "--version names tfms3, the header and MuJoCo" 'grep -q "^tfms3 library [0-9]*\.[0-9]*\.[0-9]* (header [0-9]*\.[0-9]*\.[0-9]*)$" "$TMP/version.txt" && grep -q "^MuJoCo [0-9]" "$TMP/version.txt"'
# $1 = expected status, $2 = a pattern of the one stderr line, then the arguments.
fails_with() {
    local want="$1" pat="$2" rc=0; shift 2
    "$BIN" "$@" > "$TMP/out.txt" 2> "$TMP/err.txt" || rc=$?
    [ "$rc" -eq "$want" ] && [ "$(wc -l < "$TMP/err.txt")" -eq 1 ] && grep -q -- "$pat" "$TMP/err.txt"
}
check "unknown option: exit 2, see --help" 'fails_with 2 "unknown option .--bogus.*see --help" --bogus'
check "unknown option among valid ones: exit 2" 'fails_with 2 "unknown option .--bogus" --env HalfCheetah-v5 --steps 1 --seed 1 --out "$TMP/u" --bogus'
check "missing value: exit 2, see --help" 'fails_with 2 "--out needs a value.*see --help" --env HalfCheetah-v5 --steps 1 --seed 1 --out'
check "a value given to a flag: exit 2" 'fails_with 2 "--quiet=1. takes no value" --quiet=1'
check "non-integer --steps: exit 2" 'fails_with 2 "--steps: .x. is not a non-negative integer" --steps x'
check "stray argument: exit 2" 'fails_with 2 "unexpected argument .stray" --env HalfCheetah-v5 --steps 1 --seed 1 --out "$TMP/u" stray'
check "nothing written for bad arguments" '[ ! -e "$TMP/u" ]'

QUICK=(--env HalfCheetah-v5 --seed 1 --assets "$ASSETS" --eval-every 0 --set hidden_sizes=32,32 --quiet)
sum_before="$(cat "$TMP/full"/* | md5sum)"
check "existing --out refused, naming --resume and --force" 'fails_with 2 "exists and is not empty.*--resume.*--force" "${QUICK[@]}" --steps=1 --out "$TMP/full"'
check "a refused --out is left as it was" '[ "$(cat "$TMP/full"/* | md5sum)" = "$sum_before" ]'
mkdir "$TMP/empty"
check "an existing empty --out is accepted" '"$BIN" "${QUICK[@]}" --steps=1 --out "$TMP/empty" && [ -s "$TMP/empty/config.json" ]'
mkdir "$TMP/forced"; echo junk > "$TMP/forced/progress.csv"; echo '{"round":1}' > "$TMP/forced/search.jsonl"
echo junk > "$TMP/forced/checkpoint.tfms3"
check "--force reuses a non-empty --out" '"$BIN" "${QUICK[@]}" --steps 1 --out "$TMP/forced" --force --checkpoint-every 0 && [ "$(head -1 "$TMP/forced/progress.csv")" = "env_step,episode,return,length,wall_s" ] && [ -s "$TMP/forced/checkpoint.tfms3" ]'
check "--force removes the earlier run's search.jsonl and checkpoint" '[ ! -e "$TMP/forced/search.jsonl" ] && [ "$(head -c 4 "$TMP/forced/checkpoint.tfms3")" != "junk" ]'
mkdir "$TMP/fresh"; echo junk > "$TMP/fresh/notes.txt"
check "--resume without a checkpoint starts fresh in a non-empty --out" '"$BIN" "${QUICK[@]}" --steps 1 --out "$TMP/fresh" --resume 2> "$TMP/err.txt" && grep -q "no checkpoint in" "$TMP/err.txt" && [ -s "$TMP/fresh/config.json" ]'

# Parallel search rollouts: bit-identical to one instance.
PAR=(--env HalfCheetah-v5 --variant tfms3 --surrogate gp --seed 3 --assets "$ASSETS" --eval-every 1500
     --eval-episodes 1 --set start_steps=500 --set batch_size=32 --set hidden_sizes=32,32 --quiet
     --set search_start=1000 --set search_period=1000 --set grad_window=16 --set context_size=3
     --set inner_iters=2 --set candidates=16 --set holdout_episodes=2 --set diag_every=1 --set diag_pool=4
     --set diag_episodes=1 --set episodes_per_candidate=2 --steps 2000)
untimed() { sed -E 's/"time_s":\{[^}]*\}//g; s/"wall_s":[-0-9.e+]+//g' "$1"; }
"$BIN" "${PAR[@]}" --search-envs 1 --out "$TMP/par1"
"$BIN" "${PAR[@]}" --search-envs 3 --out "$TMP/par3"
check "--search-envs 3: two rounds logged" '[ "$(grep -c "\"round\":" "$TMP/par3/search.jsonl")" -eq 2 ] && grep -q "\"true_single\":\[" "$TMP/par3/search.jsonl"'
check "--search-envs 3: search.jsonl equals --search-envs 1 (timings aside)" 'diff <(untimed "$TMP/par1/search.jsonl") <(untimed "$TMP/par3/search.jsonl") >/dev/null'
check "--search-envs 3: eval.csv and checkpoint equal --search-envs 1" 'cmp -s "$TMP/par1/eval.csv" "$TMP/par3/eval.csv" && cmp -s "$TMP/par1/checkpoint.tfms3" "$TMP/par3/checkpoint.tfms3"'
check "--search-envs 0 refused" 'fails_with 2 "--search-envs must be in 1..64" "${QUICK[@]}" --steps 1 --out "$TMP/s0" --search-envs 0'
check "--help names --search-envs" 'grep -q -- "--search-envs N" "$TMP/help.txt"'
echo "$pass passed, $fail failed"
[ "$fail" -eq 0 ]
