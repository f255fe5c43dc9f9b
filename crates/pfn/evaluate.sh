#!/usr/bin/env bash
# Evaluate a PFN checkpoint as a screening surrogate and print docs/pfn-evaluation.md:
#   bash crates/pfn/evaluate.sh [MODEL] [POOL LOGS...] > docs/pfn-evaluation.md
# MODEL defaults to models/tfms3-pfn-v2.ckpt, the pool logs to bench/pools/*/search.jsonl
# (search.jsonl files of runs with diag_every > 0). The full-size random-weight checkpoint
# build/tabpfn-full/full.ckpt (make test-tch makes it) is the sanity floor when present.
set -euo pipefail
cd "$(dirname "$0")/../.."
MODEL="${1:-models/tfms3-pfn-v2.ckpt}"
shift || true
if [ "$#" -gt 0 ]; then LOGS=("$@"); else LOGS=(bench/pools/*/search.jsonl); fi
cargo build --release --quiet -p tfms3-pfn --bin pfn-eval
E=target/release/pfn-eval
FULL=()
[ -f build/tabpfn-full/full.ckpt ] && FULL=(--full-random build/tabpfn-full/full.ckpt)
# The full-size floor costs ~7 s per task on one core: on the real pools (18 tasks) always,
# on the 2 x 300 prior tasks only with FULL_PRIOR_TOO=1 (over an hour).
FULL_PRIOR=()
[ "${FULL_PRIOR_TOO:-0}" = 1 ] && FULL_PRIOR=("${FULL[@]}")
cat <<MD
# Evaluation of the shipped PFN as a screening surrogate

Model: \`$MODEL\` (sha256 \`$(sha256sum "$MODEL" | cut -d' ' -f1)\`), 1 safepower member, as
\`surrogate = pfn\` runs it. Compared with tfms3's GP (ARD Matérn-5/2, marginal likelihood),
ridge regression (penalty by leave-one-out), a random pick$([ ${#FULL[@]} -gt 0 ] && echo ", and the full-size TabPFN v2 architecture with random weights (1 member) as a sanity floor").

The "ms per fit+predict" column is the evaluation's own timing (the PFN's includes a second
forward for the log densities) on whatever else the machine runs; the speed figure is the
benchmark's (bench/RESULTS.md).

Measures per task, then mean ± standard error over tasks:
- **Spearman** of the predicted means with the true returns of the test rows;
- **top-1 percentile**: where the true return of the argmax prediction (the candidate a
  round rolls out) ranks among the test rows, 0 = worst, 100 = best; a random pick averages 50;
- **NLL**: mean negative log density of the test returns in units of the context's return
  std (PFN: its bar distribution; GP and ridge: Gaussian), lower is better.

Produced by \`bash crates/pfn/evaluate.sh $MODEL ${LOGS[*]}\` on $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(date -u +%Y-%m-%d).

## Held-out prior tasks

Drawn from the training prior with seeds the trainer never used. "latent" scores against
the noise-free latent return instead of the noisy observation.

\`\`\`
pfn-eval prior --model $MODEL --tasks 300 ${FULL_PRIOR[*]}
pfn-eval prior --model $MODEL --tasks 300 --mixed ${FULL_PRIOR[*]}
\`\`\`

$($E prior --model "$MODEL" --tasks 300 "${FULL_PRIOR[@]}" 2>/dev/null)

$($E prior --model "$MODEL" --tasks 300 --mixed "${FULL_PRIOR[@]}" 2>/dev/null)

## Real candidate pools

All 256 screened candidates of a round's first guided iteration, rolled out by the pool
diagnostic (\`diag_every = 1, diag_pool = 256, diag_episodes = 4\`): TD3 seed 0, the paper's
round (r = 15, sigma = 0.005, r_local = 0.01). Targets: one episode on the round's reset seed,
and the mean of 4 episodes on fresh seeds. Each pool is split 3 times into 32 context rows
and 224 test rows.

\`\`\`
pfn-eval pools --model $MODEL ${LOGS[*]} ${FULL[*]}
\`\`\`

$($E pools --model "$MODEL" "${LOGS[@]}" "${FULL[@]}" 2>/dev/null)
MD
