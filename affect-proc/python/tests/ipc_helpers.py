"""What the affectrl_ipc tests share: the affectrl binaries under test and a real
session started with them.

The binaries are ``$AFFECTRL_BIN_DIR`` (scripts/test.sh sets it to the directory
``cargo test`` built), else the newest ``affectrl`` under ``<repo>/target``; a missing
binary fails the test with what to build (never a skip).
"""

import os
import signal
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
sys.path.insert(0, os.path.join(ROOT, "affect-proc", "python"))


def bin_dir():
    explicit = os.environ.get("AFFECTRL_BIN_DIR")
    candidates = [explicit] if explicit else [
        os.path.join(ROOT, "target", p) for p in ("debug", "release")
    ]
    found = [d for d in candidates if os.path.isfile(os.path.join(d, "affectrl"))]
    for d in found:
        missing = [b for b in ("world-proc", "agent-proc", "affect-proc") if not os.path.isfile(os.path.join(d, b))]
        if missing:
            found.remove(d)
    if not found:
        raise AssertionError(
            f"no affectrl with its child binaries in {candidates}: run `cargo build --workspace` "
            "(or `cargo test`, which builds them) or set AFFECTRL_BIN_DIR"
        )
    return max(found, key=lambda d: os.path.getmtime(os.path.join(d, "affectrl")))


def affectrl(*args, **kw):
    """Run ``affectrl ARGS`` to completion; returns the CompletedProcess."""
    return subprocess.run([os.path.join(bin_dir(), "affectrl"), *args], capture_output=True, text=True, **kw)


CONFIG = """
[experiment]
setting = "{setting}"
runs = {runs}
trials = {trials}
seed = 7
"""


class Session:
    """``affectrl run`` over IPC in the background, on session ``sid``."""

    def __init__(self, sid, out, setting="b", runs=1, trials=6, extra=(), config_text=None, env=None):
        self.sid = sid
        self.out = out
        cfg = os.path.join(os.path.dirname(out), f"{sid}.toml")
        with open(cfg, "w") as f:
            f.write(config_text or CONFIG.format(setting=setting, runs=runs, trials=trials))
        self.config = cfg
        # The tests read agent 0's services and count its runs: one agent unless a test
        # asks for more (``affectrl run`` would spread the runs over agents).
        if "--agents" not in extra:
            extra = (*extra, "--agents", "1")
        self.proc = subprocess.Popen(
            [os.path.join(bin_dir(), "affectrl"), "run", "--config", cfg, "--out", out, "--session", sid, *extra],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, **(env or {})},
        )

    def wait(self, timeout=180):
        try:
            out, err = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.send_signal(signal.SIGTERM)
            out, err = self.proc.communicate(timeout=30)
            raise AssertionError(f"affectrl run did not end within {timeout} s: {err}")
        self.stderr = err
        return self.proc.returncode, err

    def kill(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            self.proc.communicate(timeout=30)


def trials_without_wall(out):
    with open(os.path.join(out, "trials.csv")) as f:
        return [line.rstrip("\n").rsplit(",", 1)[0] for line in f]


def wait_for(pred, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")
