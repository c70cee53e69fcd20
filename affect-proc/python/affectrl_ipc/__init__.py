"""affectrl_ipc: Python clients of a running affectrl session over iceoryx2 0.10.

- :mod:`affectrl_ipc.messages`: every message as a ctypes structure (checked against
  the Rust types by ``tests/test_ipc_layouts.py``), their kind values, and the Rust
  side's validation.
- :class:`Client`: find a session and read ``watch``, ``view``, ``affect``, ``results``
  and ``control`` read-only (the upstream ``iceoryx2`` bindings underneath).
- :class:`AffectSource`: be the session's affect source from your own process.
- :mod:`affectrl_ipc.oracle`: the scripted oracle as an external source
  (``python -m affectrl_ipc.oracle --session ID``).

docs/clients.md has the recipes.
"""

from . import messages
from .affect_source import AffectSource, Summary
from .session import Client, Reader, SessionError, base_dir, list_sessions

__all__ = [
    "AffectSource",
    "Client",
    "Reader",
    "SessionError",
    "Summary",
    "base_dir",
    "list_sessions",
    "messages",
]
