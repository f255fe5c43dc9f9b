"""Loss curve of a pfn-train run: `python crates/pfn/plot_train.py RUN_DIR [--out PNG]`.

Left: the training loss per step (light) and its 100-step running mean; right: the held-out
loss and Spearman on the full prior (eval.csv). Default output RUN_DIR/loss.png.
"""
import argparse
import csv
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def read(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("--out")
    a = ap.parse_args()
    log = read(os.path.join(a.run, "log.csv"))
    ev = read(os.path.join(a.run, "eval.csv"))
    steps = [int(r["step"]) for r in log]
    loss = [float(r["loss"]) for r in log]
    k = 100
    run = []
    acc = 0.0
    for i, v in enumerate(loss):
        acc += v
        if i >= k:
            acc -= loss[i - k]
        run.append(acc / min(i + 1, k))
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    ax1.plot(steps, loss, color="0.8", lw=0.5, label="per step")
    ax1.plot(steps, run, color="C0", label=f"{k}-step mean")
    ax1.set_xlabel("step")
    ax1.set_ylabel("bar-distribution NLL (training batch)")
    ax1.set_title("training loss (curriculum: easy tasks first)")
    # a batch with a target far in a tail can score 10x the others: keep the bulk in view
    srt = sorted(loss)
    ax1.set_ylim(srt[0] - 0.05, srt[int(0.995 * (len(srt) - 1))] + 0.05)
    ax1.legend()
    es = [int(r["step"]) for r in ev]
    ax2.plot(es, [float(r["heldout_nll"]) for r in ev], "o-", color="C1", label="held-out NLL")
    ax2.set_xlabel("step")
    ax2.set_ylabel("NLL", color="C1")
    ax3 = ax2.twinx()
    ax3.plot(es, [float(r["heldout_spearman"]) for r in ev], "s-", color="C2", label="held-out Spearman")
    ax3.set_ylabel("Spearman", color="C2")
    ax2.set_title("held-out batches of the full prior")
    fig.tight_layout()
    out = a.out or os.path.join(a.run, "loss.png")
    fig.savefig(out, dpi=110)
    print(out)


if __name__ == "__main__":
    main()
