"""Live plot of steps per trial of a running affectrl session (docs/clients.md).

    .venv/bin/python affect-proc/python/examples/live_steps.py --session ID
    .venv/bin/python affect-proc/python/examples/live_steps.py --session ID --matplotlib

Subscribes to the session's trial records (``results``) with affectrl_ipc and draws
each finished trial as it arrives: a bar per trial in the terminal, or, with
``--matplotlib`` (if installed, e.g. in a notebook's environment), one line per run
that grows while the session runs. Ends with the session (``control``) and prints the
mean steps of each trial over the runs seen. Read-only: the numbers of a watched
session are those of an unwatched one.

In a notebook, use :func:`records` directly::

    from live_steps import records
    for r in records("demo"):
        ...  # r.run, r.trial, r.steps, r.censored, r.social_steps, r.missing_affect
"""

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from affectrl_ipc import Client, messages as m  # noqa: E402


def records(session, wait=30.0, poll=0.05):
    """Every trial record of ``session`` as it arrives, until the session ends."""
    with Client(session, name="live-steps", wait=wait) as c:
        results = c.results()
        c.control()
        while True:
            for r in results.take():
                if r.kind == m.RECORD_TRIAL:
                    yield r
            if c.ended():
                # What arrived before the end is kept for one more take().
                for r in results.take():
                    if r.kind == m.RECORD_TRIAL:
                        yield r
                return
            time.sleep(poll)


def bar(steps, cap, width=40):
    n = max(1, round(width * steps / cap)) if cap else 0
    return "#" * n


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--session", required=True, help="the session id (`affectrl session list`)")
    p.add_argument("--wait", type=float, default=30.0, help="seconds to wait for the session to start")
    p.add_argument("--matplotlib", action="store_true", help="draw with matplotlib instead of text")
    a = p.parse_args(argv)
    plot = None
    if a.matplotlib:
        import matplotlib.pyplot as plt

        plt.ion()
        fig, ax = plt.subplots()
        ax.set_xlabel("trial")
        ax.set_ylabel("steps")
        ax.set_title(f"session {a.session}")
        lines = {}
        plot = (plt, fig, ax, lines)
    by_trial = {}
    cap = None
    for r in records(a.session, wait=a.wait):
        by_trial.setdefault(r.trial, []).append(r.steps)
        if plot is None:
            if cap is None:
                cap = max(r.steps, 1)
            cap = max(cap, r.steps)
            flag = " (censored)" if r.censored else ""
            print(f"run {r.run:3} trial {r.trial:3} {r.steps:6} steps {bar(r.steps, cap)}{flag}", flush=True)
        else:
            plt, fig, ax, lines = plot
            xs, ys = lines.setdefault(r.run, ([], []))
            xs.append(r.trial)
            ys.append(r.steps)
            ax.clear()
            for run, (x, y) in sorted(lines.items()):
                ax.plot(x, y, label=f"run {run}")
            ax.legend(loc="upper right")
            fig.canvas.draw_idle()
            plt.pause(0.001)
    print("session ended; mean steps per trial:", flush=True)
    for trial in sorted(by_trial):
        v = by_trial[trial]
        print(f"  trial {trial:3}: {sum(v) / len(v):8.1f} ({len(v)} runs)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
