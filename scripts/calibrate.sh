#!/usr/bin/env bash
# Reproduce docs/calibration.md: every candidate of docs/calibration/*.toml, 50 runs of
# the non-social setting (and of settings a, b, c for the candidates that decide the
# social rule), seed 1, then the summary table.
#
#   bash scripts/calibrate.sh [RUNS] [OUT]      # defaults: 50, results/calibration
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
runs="${1:-50}"
out="${2:-$root/results/calibration}"
cd "$root"
bin="${AFFECTRL_BIN:-$root/target/release/affectrl}"
[ -n "${AFFECTRL_BIN:-}" ] || cargo build --release --bin affectrl
mkdir -p "$out"
for cfg in docs/calibration/*.toml; do
    name="$(basename "$cfg" .toml)"
    settings="none"
    case "$name" in calibrated|exit-rule) settings="none a b c" ;; esac
    for s in $settings; do
        echo "== $name, setting $s"
        "$bin" run --in-process --config "$cfg" --setting "$s" --runs "$runs" --seed 1 \
            --out "$out/$name-$s" | tail -n 2
    done
done
python3 scripts/calibration_table.py "$out" | tee "$out/table.md"
