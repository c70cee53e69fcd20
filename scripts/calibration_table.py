#!/usr/bin/env python3
"""Summarise calibration results folders as the markdown table of docs/calibration.md.

usage: calibration_table.py OUT_DIR

OUT_DIR holds one folder per candidate and setting, named CANDIDATE-SETTING, each an
`affectrl run` results folder (trials.csv, config.toml, meta.json). For each it prints
mean steps per trial block with a 95 % t-interval over runs (each run's block mean is one
observation), the median over all trials of the block, and the censored count.
"""
import csv
import math
import os
import statistics
import sys

# Two-sided 95 % t quantiles by degrees of freedom (normal beyond 120).
T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306,
       9: 2.262, 10: 2.228, 12: 2.179, 15: 2.131, 20: 2.086, 25: 2.060, 30: 2.042,
       40: 2.021, 49: 2.010, 60: 2.000, 99: 1.984, 120: 1.980}


def t95(df):
    keys = sorted(k for k in T95 if k <= df)
    return T95[keys[-1]] if df <= 120 else 1.960


PERIODS = {"a": (20, 30), "b": (20, 25), "c": (29, 45)}


def blocks_for(setting, trials):
    out = [("1-10", 1, 10)]
    if setting in PERIODS:
        lo, hi = PERIODS[setting]
        out.append((f"{lo}-{hi} (period)", lo, hi))
        out.append((f"{hi + 1}-{hi + 20} (after)", hi + 1, hi + 20))
    out.append((f"{trials - 19}-{trials}", trials - 19, trials))
    return out


def summarise(folder):
    rows = list(csv.DictReader(open(os.path.join(folder, "trials.csv"))))
    by_run = {}
    for r in rows:
        by_run.setdefault(int(r["run"]), []).append(r)
    trials = max(int(r["trial"]) for r in rows)
    return rows, by_run, trials


def block_stats(rows, by_run, lo, hi):
    sel = [r for r in rows if lo <= int(r["trial"]) <= hi]
    steps = [int(r["steps"]) for r in sel]
    per_run = [statistics.mean(v) for v in
               ([int(r["steps"]) for r in rs if lo <= int(r["trial"]) <= hi] for rs in by_run.values())
               if v]
    mean = statistics.mean(per_run)
    half = t95(len(per_run) - 1) * statistics.stdev(per_run) / math.sqrt(len(per_run)) \
        if len(per_run) > 1 else float("nan")
    censored = sum(1 for r in sel if r["censored"] == "1")
    return mean, half, statistics.median(steps), censored


def main():
    out = sys.argv[1]
    print("| candidate | setting | runs | block | mean [95 % CI] | median | censored |")
    print("|---|---|---|---|---|---|---|")
    for name in sorted(os.listdir(out)):
        folder = os.path.join(out, name)
        if not os.path.isfile(os.path.join(folder, "trials.csv")):
            continue
        candidate, setting = name.rsplit("-", 1)
        rows, by_run, trials = summarise(folder)
        first = None
        for label, lo, hi in blocks_for(setting, trials):
            mean, half, median, censored = block_stats(rows, by_run, lo, hi)
            first = mean if first is None else first
            print(f"| {candidate} | {setting} | {len(by_run)} | {label} | "
                  f"{mean:.0f} [{mean - half:.0f}, {mean + half:.0f}] | {median:.0f} | {censored} |")
        mean_last = block_stats(rows, by_run, trials - 19, trials)[0]
        print(f"| {candidate} | {setting} | {len(by_run)} | last 20 / first 10 | "
              f"**{mean_last / first:.2f}** | | |")


def run_block_means(folder, lo, hi):
    _, by_run, _ = summarise(folder)
    return {run: statistics.mean(int(r["steps"]) for r in rs if lo <= int(r["trial"]) <= hi)
            for run, rs in by_run.items()}


def social_effects(out):
    """Paired differences social − none (run k of both uses seed (S, k))."""
    print()
    print("| candidate | setting | block | social − none, mean [95 % CI] | runs |")
    print("|---|---|---|---|---|")
    for name in sorted(os.listdir(out)):
        if not name.endswith("-none"):
            continue
        candidate = name[: -len("-none")]
        for setting, (lo, hi) in PERIODS.items():
            folder = os.path.join(out, f"{candidate}-{setting}")
            if not os.path.isfile(os.path.join(folder, "trials.csv")):
                continue
            for label, a, b in [("period", lo, hi), ("20 after", hi + 1, hi + 20),
                                ("181-200", 181, 200)]:
                base = run_block_means(os.path.join(out, name), a, b)
                soc = run_block_means(folder, a, b)
                d = [soc[k] - base[k] for k in sorted(base) if k in soc]
                mean = statistics.mean(d)
                half = t95(len(d) - 1) * statistics.stdev(d) / math.sqrt(len(d))
                print(f"| {candidate} | {setting} | {label} {a}-{b} | "
                      f"{mean:+.0f} [{mean - half:+.0f}, {mean + half:+.0f}] | {len(d)} |")


if __name__ == "__main__":
    main()
    social_effects(sys.argv[1])
