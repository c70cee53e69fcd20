"""The ctypes messages of affectrl_ipc against the Rust types: every size, alignment,
field name, offset, size and type, every iceoryx2 type name and every kind value must
equal what ``affectrl session layouts`` prints (read from the Rust types with
size_of/align_of/offset_of!). A changed Rust message fails here until
affectrl_ipc/messages.py follows.
"""

import ctypes
import json

import pytest

from ipc_helpers import affectrl  # noqa: F401 (sets sys.path)

from affectrl_ipc import messages as m  # noqa: E402


@pytest.fixture(scope="module")
def layouts():
    r = affectrl("session", "layouts")
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def ctype_label(t):
    """The Rust spelling of a ctypes field type: u8, f32, [f32; 24], PoseMsg."""
    if issubclass(t, ctypes.Array):
        return f"[{ctype_label(t._type_)}; {t._length_}]"
    if issubclass(t, ctypes.Structure):
        return t.__name__
    sign = {ctypes.c_uint8: "u", ctypes.c_uint16: "u", ctypes.c_uint32: "u", ctypes.c_uint64: "u",
            ctypes.c_int8: "i", ctypes.c_int16: "i", ctypes.c_int32: "i", ctypes.c_int64: "i"}
    if t in (ctypes.c_float, ctypes.c_double):
        return f"f{8 * ctypes.sizeof(t)}"
    return f"{sign[t]}{8 * ctypes.sizeof(t)}"


def python_layout(cls):
    return {
        "name": cls.__name__,
        "type_name": cls.type_name(),
        "size": ctypes.sizeof(cls),
        "align": ctypes.alignment(cls),
        "fields": [
            {
                "name": name,
                "offset": getattr(cls, name).offset,
                "size": getattr(cls, name).size,
                "align": ctypes.alignment(t),
                "type": ctype_label(t),
            }
            for name, t in cls._fields_
        ],
    }


def test_every_rust_message_has_a_ctypes_twin_with_the_same_layout(layouts):
    rust = {msg["name"]: msg for msg in layouts["messages"]}
    ours = {cls.__name__: cls for cls in m.MESSAGES}
    assert sorted(rust) == sorted(ours)
    for name, want in rust.items():
        assert python_layout(ours[name]) == want, name


def test_the_iceoryx2_bindings_match_the_rust_side(layouts):
    import importlib.metadata

    assert importlib.metadata.version("iceoryx2") == layouts["iceoryx2"]


def test_kind_values_match_the_rust_constants(layouts):
    c = {group: {x["name"]: x["value"] for x in values} for group, values in layouts["constants"].items()}
    assert c["ActKind"] == {"reset": m.ACT_RESET, "step": m.ACT_STEP, "quit": m.ACT_QUIT}
    assert c["AffectKind"] == {"judgement": m.AFFECT_JUDGEMENT, "abstain": m.AFFECT_ABSTAIN}
    assert c["ControlKind"] == {"stop": m.CONTROL_STOP, "retire_affect": m.CONTROL_RETIRE_AFFECT}
    assert c["SourceKind"] == {name: i for i, name in enumerate(m.SOURCE_KINDS)}
    assert c["Expression"] == {name: i for i, name in enumerate(m.EXPRESSIONS)}
    assert c["RecordKind"] == {"trial": m.RECORD_TRIAL, "done": m.RECORD_DONE}
    assert c["Status"] == {"ok": m.STATUS_OK, "rejected": m.STATUS_REJECTED}
    assert c["Limits"] == {
        "percept_len": m.PERCEPT_LEN,
        "actions": m.ACTIONS,
        "headings": m.HEADINGS,
        "all_agents": m.ALL_AGENTS,
    }


def test_a_changed_layout_is_caught():
    # The comparison itself must be able to fail: a ctypes twin with one field moved.
    class ViewMsg(ctypes.Structure):
        _fields_ = [("run", ctypes.c_uint32), ("view", m.View), ("crossing", ctypes.c_uint8),
                    ("_pad", ctypes.c_uint8 * 3)]
        type_name = staticmethod(lambda: "affectrl::ViewMsg")

    assert python_layout(ViewMsg) != python_layout(m.ViewMsg)


def test_python_validation_agrees_with_the_rust_rules():
    v = m.ViewMsg()
    v.view.trial, v.view.step, v.crossing = 1, 1, 1
    assert m.view_msg_error(v) is None
    bad = m.ViewMsg.from_buffer_copy(bytes(v))
    bad.view.after.x = float("nan")
    assert "after position" in m.view_msg_error(bad)
    bad = m.ViewMsg.from_buffer_copy(bytes(v))
    bad.view.action = 5
    assert "action 5" in m.view_msg_error(bad)
    bad = m.ViewMsg.from_buffer_copy(bytes(v))
    bad.view.before.heading = 16
    assert "heading 16" in m.view_msg_error(bad)
    bad = m.ViewMsg.from_buffer_copy(bytes(v))
    bad.view.step = 0
    assert "count from 1" in m.view_msg_error(bad)
    a = m.Affect(face=1)
    a.intensities[3] = 1.0
    assert m.affect_error(a) is None and a.dominant() == "happy"
    a.intensities[2] = 1.0
    assert a.dominant() == "neutral"  # a tie
    a.intensities[2] = 1.5
    assert "fear" in m.affect_error(a)
    a.intensities[2] = 0.0
    a.source = 7
    assert "source kind 7" in m.affect_error(a)
