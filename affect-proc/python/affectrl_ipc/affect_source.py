"""Be the affect source of a running session from your own Python process.

What ``affectrl affect --session ID`` does (affect-proc/src/publish.rs), in Python
with the upstream iceoryx2 bindings:

1. join the session (node ``affect``, the name the launcher looks for), open the wake
   event, ``control``, and per agent ``view`` (subscriber), ``affect`` (publisher) and
   its event (notifier);
2. publish ``Control::RetireAffect`` with this process's start time: every affect
   process started before it ends (the newest always wins);
3. for every view of every agent, in order: validate it as the Rust side does (poses,
   action, flags, the agent of the service, strictly increasing ``seq``; a bad one is
   counted and not shown), ask ``judge(view_msg)``, and publish exactly one
   ``AffectMsg`` naming the view: ``Judgement`` with the sample, or ``Abstain`` when
   ``judge`` returned None;
4. end at ``Control::Stop`` (the launcher's end), at a newer affect process's
   ``RetireAffect``, when the launcher is gone, or at :meth:`AffectSource.stop` / a
   stop signal; then drop every port (hand back: ``affectrl affect --session ID`` takes
   over again the same way).

``judge`` returns None, an :class:`~affectrl_ipc.messages.Affect`, or seven
intensities in [0, 1] (angry, disgust, fear, happy, sad, surprise, neutral). A sample
that fails ``Affect::validate`` is counted as a rejected answer and published as
``Abstain`` (the agent never waits for an answer that does not come).
"""

import ctypes
import os
import signal
import time

import iceoryx2 as iox

from . import messages as m
from .session import Client, SessionError, _lock_held, _process_alive


class Summary:
    """What the source did (the counts ``affectrl affect`` prints)."""

    def __init__(self):
        self.views = 0
        self.judgements = 0
        self.abstentions = 0
        self.rejected = {}
        self.end = None

    def reject(self, what, why):
        n = self.rejected.get(what, 0) + 1
        self.rejected[what] = n
        if n <= 5:
            print(f"affectrl_ipc affect source: rejected {what}: {why}", flush=True)

    def line(self):
        total = sum(self.rejected.values())
        detail = ", ".join(f"{k} {v}" for k, v in sorted(self.rejected.items()))
        rejected = f"rejected {total} messages" + (f" ({detail})" if detail else "")
        return (
            f"{self.end}; {self.views} views, {self.judgements} judgements, "
            f"{self.abstentions} abstentions; {rejected}"
        )


def _monotonic_ns():
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


def _as_affect(answer, view_msg, seq):
    if answer is None or isinstance(answer, m.Affect):
        return answer
    values = [float(v) for v in answer]
    if len(values) != len(m.EXPRESSIONS):
        raise ValueError(f"{len(values)} intensities, not {len(m.EXPRESSIONS)}")
    a = m.Affect()
    a.seq = seq
    a.trial = view_msg.view.trial
    a.step = view_msg.view.step
    a.timestamp_ns = _monotonic_ns()
    for i, v in enumerate(values):
        a.intensities[i] = v
    a.face = 1
    a.source = m.SOURCE_PYTHON
    return a


class AffectSource:
    """The affect source of session ``session_id``: ``judge(view_msg)`` answers every
    judged step. :meth:`serve` runs until the session ends or the source is retired."""

    def __init__(self, session_id, judge, wait=0.0, handle_signals=True):
        self.judge = judge
        self.client = Client(session_id, name="affect", wait=wait)
        self.summary = Summary()
        self._stop = False
        self.generation = _monotonic_ns()
        self.pid = os.getpid()
        if handle_signals:
            for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
                signal.signal(sig, lambda *_: self.stop())
        node = self.client._node
        sid = self.client.id
        try:
            wake = node.service_builder(iox.ServiceName.new(f"affectrl/{sid}/affect/wake")).event().open()
            self._wake_listener = wake.listener_builder().create()
            self._wake_notifier = wake.notifier_builder().create()
            control = (
                node.service_builder(iox.ServiceName.new(f"affectrl/{sid}/control"))
                .publish_subscribe(m.Control)
                .open()
            )
            self._control_sub = control.subscriber_builder().create()
            self._control_pub = control.publisher_builder().create()
            self._ports = []
            for k in range(self.client.agents):
                views = (
                    node.service_builder(iox.ServiceName.new(f"affectrl/{sid}/{k}/view"))
                    .publish_subscribe(m.ViewMsg)
                    .open()
                    .subscriber_builder()
                    .buffer_size(64)
                    .create()
                )
                affect = (
                    node.service_builder(iox.ServiceName.new(f"affectrl/{sid}/{k}/affect"))
                    .publish_subscribe(m.AffectMsg)
                    .open()
                    .publisher_builder()
                    .create()
                )
                notify = (
                    node.service_builder(iox.ServiceName.new(f"affectrl/{sid}/{k}/affect"))
                    .event()
                    .open()
                    .notifier_builder()
                    .create()
                )
                self._ports.append({"views": views, "affect": affect, "notify": notify, "last_seq": 0})
        except Exception as e:  # noqa: BLE001 (the bindings raise their own types)
            self.close()
            raise SessionError(f"session {sid}: joining as the affect source: {type(e).__name__} {e}") from None
        self._control_seq = 0

    def stop(self):
        self._stop = True

    def _retire_others(self):
        self._control_seq += 1
        c = m.Control(seq=self._control_seq, generation=self.generation, sender_pid=self.pid, kind=m.CONTROL_RETIRE_AFFECT)
        self._control_pub.send_copy(c)
        self._wake_notifier.notify()

    def _launcher_gone(self):
        d = self.client.dir
        return not (
            os.path.exists(os.path.join(d, "session.json"))
            and _process_alive(self.client.launcher_pid)
            and _lock_held(os.path.join(d, "launcher.lock"))
        )

    def _answer(self, port, k, msg, answer):
        s = self.summary
        kind = m.AFFECT_ABSTAIN
        affect = m.Affect()
        if answer is not None:
            answer.agent = k
            why = m.affect_error(answer)
            if why is None:
                kind, affect = m.AFFECT_JUDGEMENT, answer
            else:
                s.reject("answer", f"agent {k} view seq {msg.view.seq}: {why}")
        if kind == m.AFFECT_JUDGEMENT:
            s.judgements += 1
        else:
            s.abstentions += 1
        out = m.AffectMsg(
            affect=affect,
            view_seq=msg.view.seq,
            t_publish_ns=_monotonic_ns(),
            agent=k,
            run=msg.run,
            trial=msg.view.trial,
            step=msg.view.step,
            kind=kind,
        )
        port["affect"].send_copy(out)
        port["notify"].notify()

    def _drain_control(self):
        while True:
            sample = self._control_sub.receive()
            if sample is None:
                return None
            c = m.Control.from_buffer_copy(ctypes.string_at(sample.payload_ptr, ctypes.sizeof(m.Control)))
            sample.delete()
            why = m.control_error(c)
            if why is not None:
                self.summary.reject("control", why)
            elif c.kind == m.CONTROL_STOP:
                return "stopped"
            elif c.sender_pid == self.pid:
                continue
            elif (c.generation, c.sender_pid) > (self.generation, self.pid):
                return "retired by another replacement"
            else:
                # An older affect process connected after us: it is the one to go.
                self._retire_others()

    def serve(self):
        """Answer judged steps until the end; returns the :class:`Summary`."""
        s = self.summary
        size = ctypes.sizeof(m.ViewMsg)
        self._retire_others()
        print(
            f"affectrl_ipc affect source {self.pid}: serving session {self.client.id} ({self.client.agents} agents)",
            flush=True,
        )
        last_check = time.monotonic()
        try:
            while True:
                if self._stop:
                    s.end = "stopped"
                    break
                end = self._drain_control()
                if end:
                    s.end = end
                    break
                for k, port in enumerate(self._ports):
                    while True:
                        sample = port["views"].receive()
                        if sample is None:
                            break
                        msg = m.ViewMsg.from_buffer_copy(ctypes.string_at(sample.payload_ptr, size))
                        sample.delete()
                        why = m.view_msg_error(msg)
                        if why is not None:
                            s.reject("view", f"agent {k} view seq {msg.view.seq}: {why}")
                            continue
                        if msg.view.agent != k:
                            s.reject("view", f"view for agent {msg.view.agent} on the service of agent {k}")
                            continue
                        if msg.view.seq <= port["last_seq"]:
                            s.reject(
                                "view",
                                f"agent {k}: view seq {msg.view.seq} after {port['last_seq']} (sequence numbers must increase)",
                            )
                            continue
                        port["last_seq"] = msg.view.seq
                        s.views += 1
                        try:
                            answer = _as_affect(self.judge(msg), msg, s.judgements + 1)
                        except ValueError as e:
                            s.reject("answer", f"agent {k} view seq {msg.view.seq}: {e}")
                            answer = None
                        self._answer(port, k, msg, answer)
                now = time.monotonic()
                if now - last_check >= 1.0:
                    last_check = now
                    if self._launcher_gone():
                        s.end = "the session ended"
                        break
                # Woken by the worlds (a view) or by a control message; drained by the
                # call itself (it returns the event ids that arrived).
                try:
                    self._wake_listener.timed_wait(iox.Duration.from_millis(250))
                except Exception:  # noqa: BLE001 (InterruptSignal: a stop signal; seen above)
                    pass
        finally:
            self.close()
        return s

    def close(self):
        """Drop every port, then the node (idempotent)."""
        for attr in ("_wake_listener", "_wake_notifier", "_control_sub", "_control_pub"):
            port = getattr(self, attr, None)
            if port is not None:
                port.delete()
                setattr(self, attr, None)
        for port in getattr(self, "_ports", []):
            for key in ("views", "affect", "notify"):
                port[key].delete()
        self._ports = []
        self.client.close()
