#!/usr/bin/env bash
# The whole test suite, as CI runs it (.ci/run calls exactly this):
#   1. the Python virtual environment with the pinned OpenCV/LiteRT packages
#      (scripts/setup-python.sh; a no-op when it is up to date),
#   2. formatting and lints,
#   3. every Rust test (unit tests, and integration tests that start real processes
#      over real iceoryx2 and a real embedded Python; `--all-features` turns on
#      affect-proc's opt-in `python` feature),
#   4. the Python tests: the classifier on real face images, and affectrl_ipc against
#      real sessions with the upstream iceoryx2 bindings; the Gymnasium package (gym/)
#      built as a wheel into the venv, Gymnasium's check_env and vector checks, and its
#      identity tests against the `affectrl` binary,
#   5. docs/slurm-reproduce.sh on a real one-node Slurm (scripts/test-slurm.sh; needs
#      root: installs slurm-wlm and munge when missing), with the binary step 3 built.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

# System tools the integration tests drive: tmux (the viewer as a person sees it),
# kill (procps), useradd (the other-user test), Chromium and its WebDriver (the
# study's pages in a real headless browser). Installed when missing and root.
missing=()
command -v tmux >/dev/null 2>&1 || missing+=(tmux)
command -v chromium >/dev/null 2>&1 || missing+=(chromium)
command -v chromedriver >/dev/null 2>&1 || missing+=(chromium-driver)
command -v kill >/dev/null 2>&1 || missing+=(procps)
command -v useradd >/dev/null 2>&1 || missing+=(passwd)
if [ "${#missing[@]}" -gt 0 ]; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "== installing ${missing[*]}"
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
    else
        echo "test.sh: error: missing ${missing[*]}; install them (Debian: apt-get install ${missing[*]})" >&2
        exit 1
    fi
fi

# Each stage prints its name, and the previous stage's seconds, so a CI log shows
# where the time went.
stage_name="" stage_start=$SECONDS
stage() {
    if [ -n "$stage_name" ]; then echo "== $stage_name: $((SECONDS - stage_start)) s"; fi
    stage_name="$1" stage_start=$SECONDS
    [ -z "$1" ] || echo "== $1"
}

stage "python environment (scripts/setup-python.sh)"
bash scripts/setup-python.sh
export AFFECTRL_VENV="${AFFECTRL_VENV:-$root/.venv}"
# PyO3 builds against the venv's interpreter (and so links its libpython).
export PYO3_PYTHON="$AFFECTRL_VENV/bin/python"

stage "cargo fmt --check"
cargo fmt --all -- --check
stage "cargo clippy"
cargo clippy --workspace --all-targets --all-features -- -D warnings
stage "cargo test"
# The integration tests start the binaries of the workspace (tests/common:
# ensure_children builds them with these same flags, so it finds them up to date).
cargo test --workspace --all-features
# `cargo test` built the command in the test profile (opt-level 2): no second build.
target="${CARGO_TARGET_DIR:-target}"
[[ "$target" == /* ]] || target="$root/$target"
stage "python tests"
# The affectrl_ipc tests (test_ipc_*.py) run real sessions with the binaries `cargo
# test` built, through the upstream iceoryx2 bindings setup-python.sh installed.
AFFECTRL_BIN_DIR="$target/debug" "$AFFECTRL_VENV/bin/python" -m pytest affect-proc/python/tests -q
stage "gymnasium package (gym/): its wheel, check_env, the vector checks, the identity tests, the example"
# The wheel of affectrl_gym, built as `pip install ./gym` builds it (pyproject.toml,
# maturin's build backend, the release profile), with the venv's pinned maturin (no build
# isolation: no download; the backend runs `maturin` from PATH), then installed into the
# venv; the tests compare it with the `affectrl` that `cargo test` built.
rm -rf "$target/gym-wheel"
PATH="$AFFECTRL_VENV/bin:$PATH" "$AFFECTRL_VENV/bin/python" -m pip wheel --disable-pip-version-check --no-input -q \
    --no-build-isolation --no-deps ./gym -w "$target/gym-wheel"
"$AFFECTRL_VENV/bin/python" -m pip install --disable-pip-version-check --no-input -q --force-reinstall --no-deps "$target"/gym-wheel/affectrl_gym-*.whl
AFFECTRL_BIN_DIR="$target/debug" "$AFFECTRL_VENV/bin/python" -m pytest gym/tests -v -p no:cacheprovider
stage "slurm (docs/slurm-reproduce.sh on a one-node cluster)"
AFFECTRL="$target/debug/affectrl" bash scripts/test-slurm.sh
stage ""
echo "== all passed in $SECONDS s"
