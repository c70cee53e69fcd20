"""Find a running affectrl session and read its services with the upstream iceoryx2
Python bindings (``iceoryx2==0.10.0``), read-only.

A session ``ID`` lives in ``BASE/ID/`` (``BASE``: ``AFFECTRL_IPC_DIR``, else
``$XDG_RUNTIME_DIR/affectrl``, else ``/tmp/affectrl-UID``, as ipc/src/session.rs
decides). Its iceoryx2 config (prefix and root) is ``BASE/ID/config/iceoryx2.toml``,
written by the launcher. ``BASE/ID/ready`` appears once every process of the session
is connected; a client joins only then (the launcher and the agents count subscribers
to see whether their peers are there).

What a client may do: subscribe to ``watch`` (every step), ``view`` (the judged
steps), ``affect`` (the answers), ``results`` (trial records) and ``control`` (the end
of the session). Each sample is copied out and released at once, so a client never
holds iceoryx2 samples (no ``ExceedsMaxBorrows``). A client never creates a service:
it only opens existing ones, so it cannot change a session's limits, and it never
creates a node unless the session is running, so a client that outlives its session
does not bring its folder back.
"""

import ctypes
import errno
import fcntl
import json
import os
import time
import tomllib

import iceoryx2 as iox

from . import messages as m

NAMESPACE_LEN = 3 + 6 + 1  # "afr" + six base-36 digits + "_"
MAX_SESSION_ID = 12
PATH_BUDGET = 72


class SessionError(Exception):
    """One line saying what is wrong with a session or a port, and what to do."""


def base_dir():
    """The directory of this user's sessions (ipc::base_dir)."""
    explicit = os.environ.get("AFFECTRL_IPC_DIR")
    if explicit is not None:
        return explicit
    run = os.environ.get("XDG_RUNTIME_DIR")
    if run:
        d = os.path.join(run, "affectrl")
        root = os.path.join(d, "x" * MAX_SESSION_ID, "iox/")
        if len(root.encode()) + NAMESPACE_LEN + MAX_SESSION_ID + 1 <= PATH_BUDGET:
            return d
    return f"/tmp/affectrl-{os.geteuid()}"


def _process_alive(pid):
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except OSError as e:
        return e.errno == errno.EPERM
    return True


def _lock_held(path):
    """Does a launcher hold ``launcher.lock`` (an exclusive flock)?"""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


_LOGGING_SET = False


def quiet_iceoryx2():
    """iceoryx2's own log at errors only unless IOX2_LOG_LEVEL says otherwise (its
    warnings print whole builder dumps)."""
    global _LOGGING_SET
    if not _LOGGING_SET:
        iox.set_log_level_from_env_or(iox.LogLevel.Fatal)
        _LOGGING_SET = True


def list_sessions():
    """Ids of the session folders under :func:`base_dir` (running or not)."""
    base = base_dir()
    try:
        names = sorted(os.listdir(base))
    except OSError:
        return []
    return [
        n
        for n in names
        if n.isascii() and n.isalnum() and len(n) <= MAX_SESSION_ID
        and os.path.isdir(os.path.join(base, n))
    ]


def _value(x):
    """A binding attribute that is a method in some versions and a property in others."""
    return x() if callable(x) else x


def _service_name(text):
    return iox.ServiceName.new(text)


def _open_error_line(service, e):
    name = type(e).__name__
    text = str(e) or repr(e)
    return f"opening {service}: {name} {text}".strip()


class Reader:
    """A subscriber of one service: :meth:`take` drains what arrived (copies)."""

    def __init__(self, client, service, kind, subscriber, message_type):
        self.client = client
        self.service = service
        self.kind = kind
        self._subscriber = subscriber
        self.message_type = message_type
        self._size = ctypes.sizeof(message_type)
        # What arrived before the port was closed (at the end), still to be taken.
        self._left = []

    def take(self, limit=4096):
        """Every message that arrived since the last call (oldest first), at most
        ``limit``; each sample is copied and released at once. After the end the
        messages that had arrived before it are still returned, once."""
        out, self._left = self._left[:limit], self._left[limit:]
        sub = self._subscriber
        if sub is None:
            return out
        while len(out) < limit:
            sample = sub.receive()
            if sample is None:
                break
            out.append(self.message_type.from_buffer_copy(ctypes.string_at(sample.payload_ptr, self._size)))
            sample.delete()
        return out

    def close(self):
        """Keep what has arrived (for :meth:`take`), then drop the port."""
        if self._subscriber is not None:
            self._left = self.take(limit=1 << 30)
            self._subscriber.delete()
            self._subscriber = None


class Client:
    """A read-only client of session ``session_id``.

    >>> with Client("demo") as c:
    ...     watch = c.watch(0)
    ...     while not c.ended():
    ...         for v in watch.take(): print(v.view.trial, v.view.step)
    ...         time.sleep(0.05)

    ``name`` is the iceoryx2 node name (what ``affectrl session list`` and
    ``iox2 node list`` show). With ``wait`` (seconds) it waits for the session to start
    and connect; otherwise a session that is not running raises :class:`SessionError`.
    """

    def __init__(self, session_id, name="py-client", wait=0.0):
        quiet_iceoryx2()
        if not (session_id.isascii() and session_id.isalnum() and 0 < len(session_id) <= MAX_SESSION_ID):
            raise SessionError(f"session id {session_id!r} must be 1 to 12 ASCII letters or digits")
        self.id = session_id
        self.dir = os.path.join(base_dir(), session_id)
        self.name = name
        self._node = None
        self._readers = []
        self._control = None
        self._stopped = False
        self.end_reason = None
        self._last_check = 0.0
        deadline = time.monotonic() + wait
        while True:
            why = self.not_ready()
            if why is None:
                break
            if time.monotonic() >= deadline:
                raise SessionError(why)
            time.sleep(0.1)
        self.info = self._read_json("session.json")
        self.agents = int(self.info["agents"])
        self.launcher_pid = int(self.info["launcher_pid"])
        with open(os.path.join(self.dir, "config.toml"), "rb") as f:
            self.config = tomllib.load(f)
        cfg_path = self.iox_config_file()
        try:
            self.iox_config = iox.config.from_file(iox.FilePath.new(cfg_path))
        except Exception as e:  # noqa: BLE001 (the bindings raise their own types)
            raise SessionError(f"session {session_id}: reading {cfg_path}: {type(e).__name__} {e}") from None
        try:
            self._node = (
                iox.NodeBuilder.new()
                .name(iox.NodeName.new(name))
                .config(self.iox_config)
                .signal_handling_mode(iox.SignalHandlingMode.Disabled)
                .create(iox.ServiceType.Ipc)
            )
        except Exception as e:  # noqa: BLE001
            raise SessionError(f"session {session_id}: creating node {name}: {type(e).__name__} {e}") from None
        # The session may have ended between the check and the node: never stay in a
        # folder the launcher removed.
        if not os.path.exists(os.path.join(self.dir, "session.json")):
            self.close()
            raise SessionError(f"session {session_id} ended while joining")

    # ----- the session's state -------------------------------------------------------

    def _read_json(self, name):
        with open(os.path.join(self.dir, name)) as f:
            return json.load(f)

    def iox_config_file(self):
        return os.path.join(self.dir, "config", "iceoryx2.toml")

    def not_ready(self):
        """Why the session cannot be joined now (None when it can)."""
        info_file = os.path.join(self.dir, "session.json")
        if not os.path.exists(info_file):
            return f"session {self.id} is not running ({info_file} does not exist)"
        try:
            pid = int(self._read_json("session.json")["launcher_pid"])
        except (OSError, ValueError, KeyError) as e:
            return f"session {self.id}: {info_file}: {e}"
        if not (_process_alive(pid) and _lock_held(os.path.join(self.dir, "launcher.lock"))):
            return f"session {self.id} is not running (its launcher, pid {pid}, is gone)"
        if not os.path.exists(os.path.join(self.dir, "ready")):
            return f"session {self.id} is starting (its processes are not all connected yet)"
        if not os.path.exists(self.iox_config_file()):
            return f"session {self.id}: {self.iox_config_file()} does not exist"
        return None

    def ended(self, now=False):
        """Has the session ended? ``Control::Stop`` arrived (when :meth:`control` is
        open), or the launcher is gone or the session folder removed (checked at most
        every 0.2 s, or at once with ``now``). Once ended, every port and the node are closed, so the launcher
        can remove the session."""
        if self._stopped:
            return True
        if self._node is None:
            self._stopped, self.end_reason = True, "closed"
            return True
        if self._control is not None:
            for c in self._control.take():
                if c.kind == m.CONTROL_STOP:
                    self._stopped, self.end_reason = True, "control: stop"
        if not self._stopped:
            force, t = now, time.monotonic()
            if force or t - self._last_check >= 0.2:
                self._last_check = t
                if not os.path.exists(os.path.join(self.dir, "session.json")):
                    self._stopped, self.end_reason = True, "launcher gone (the session was removed)"
                elif not (
                    _process_alive(self.launcher_pid)
                    and _lock_held(os.path.join(self.dir, "launcher.lock"))
                ):
                    self._stopped, self.end_reason = True, "launcher gone"
        if self._stopped:
            self.close()
        return self._stopped

    # ----- ports -----------------------------------------------------------------------

    def _check_agent(self, agent):
        if not 0 <= agent < self.agents:
            raise SessionError(f"session {self.id} has {self.agents} agent(s) (0..{self.agents - 1}), not agent {agent}")

    def _subscribe(self, tail, kind, message_type, buffer_size):
        if self._node is None or self.ended():
            raise SessionError(f"session {self.id} has ended ({self.end_reason}); the client is closed")
        service = f"affectrl/{self.id}/{tail}"
        try:
            factory = self._node.service_builder(_service_name(service)).publish_subscribe(message_type).open()
        except Exception as e:  # noqa: BLE001
            if self.ended(now=True):
                raise SessionError(f"session {self.id} has ended ({self.end_reason}); the client is closed") from None
            raise SessionError(_open_error_line(service, e)) from None
        try:
            builder = factory.subscriber_builder()
            if buffer_size is not None:
                builder = builder.buffer_size(buffer_size)
            subscriber = builder.create()
        except Exception as e:  # noqa: BLE001
            limit = _value(_value(factory.static_config).max_subscribers)
            taken = _value(_value(factory.dynamic_config).number_of_subscribers)
            raise SessionError(
                f"{service}: no free subscriber slot ({taken} of at most {limit} taken): {type(e).__name__}"
            ) from None
        reader = Reader(self, service, kind, subscriber, message_type)
        reader._factory = factory
        self._readers.append(reader)
        return reader

    def watch(self, agent=0, buffer_size=256):
        """Every step of agent ``agent`` (``ViewMsg``; the world publishes while someone
        subscribes). A slow reader loses the oldest."""
        self._check_agent(agent)
        return self._subscribe(f"{agent}/watch", "watch", m.ViewMsg, buffer_size)

    def view(self, agent=0, buffer_size=64):
        """The judged steps of agent ``agent`` (``ViewMsg``, what the affect source sees)."""
        self._check_agent(agent)
        return self._subscribe(f"{agent}/view", "view", m.ViewMsg, buffer_size)

    def affect(self, agent=0, buffer_size=16):
        """The answers to agent ``agent``'s judged steps (``AffectMsg``)."""
        self._check_agent(agent)
        return self._subscribe(f"{agent}/affect", "affect", m.AffectMsg, buffer_size)

    def results(self, buffer_size=1024):
        """Trial records of every agent (``TrialRecordMsg``; ``kind`` done after an
        agent's last trial)."""
        return self._subscribe("results", "results", m.TrialRecordMsg, buffer_size)

    def control(self):
        """Control messages (``Control``); :meth:`ended` reads them once opened."""
        if self._control is None:
            self._control = self._subscribe("control", "control", m.Control, 8)
        return self._control

    def close(self):
        """Drop every port, then the node (idempotent)."""
        for r in self._readers:
            r.close()
        self._readers = []
        self._control = None
        if self._node is not None:
            node, self._node = self._node, None
            del node

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
