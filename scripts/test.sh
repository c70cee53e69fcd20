#!/usr/bin/env bash
# The whole test suite, as CI runs it (.ci/run calls exactly this):
#   1. the Python virtual environment with the pinned OpenCV/LiteRT packages
#      (scripts/setup-python.sh; a no-op when it is up to date),
#   2. formatting and lints,
#   3. every Rust test (unit tests, and integration tests that start real processes
#      over real iceoryx2 and a real embedded Python),
#   4. the Python classifier's tests on real face images.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

bash scripts/setup-python.sh
export AFFECTRL_VENV="${AFFECTRL_VENV:-$root/.venv}"
# PyO3 builds against the venv's interpreter (and so links its libpython).
export PYO3_PYTHON="$AFFECTRL_VENV/bin/python"

echo "== cargo fmt --check"
cargo fmt --all -- --check
echo "== cargo clippy"
cargo clippy --workspace --all-targets -- -D warnings
echo "== cargo test"
cargo test --workspace
echo "== python tests"
"$AFFECTRL_VENV/bin/python" -m pytest affect-proc/python/tests -q
