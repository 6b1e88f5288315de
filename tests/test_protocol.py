"""The dialect: private ids, reuse of common, generated bindings never stale, documentation."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import firmware_proto

REUSED_FROM_COMMON = ("HEARTBEAT", "STATUSTEXT", "ODOMETRY", "GIMBAL_DEVICE_ATTITUDE_STATUS",
                      "DATA_TRANSMISSION_HANDSHAKE", "ENCAPSULATED_DATA")


def own_messages() -> list[ET.Element]:
    return ET.parse(firmware_proto.XML_PATH).getroot().findall("./messages/message")


def test_own_messages_use_the_private_id_range_and_include_common():
    root = ET.parse(firmware_proto.XML_PATH).getroot()
    assert [e.text for e in root.findall("include")] == ["common.xml"]
    lo, hi = firmware_proto.PRIVATE_ID_RANGE
    ids = [int(m.get("id")) for m in own_messages()]
    assert ids and all(lo <= i <= hi for i in ids)
    names = {m.get("name") for m in own_messages()}
    assert {"ENV_IDENTIFICATION", "ENV_LANDMARK_OBSERVATION", "ENV_EXPLORATION_STATUS"} <= names


def test_private_ids_collide_with_no_dialect_shipped_with_pymavlink():
    import pymavlink

    ours = {int(m.get("id")) for m in own_messages()}
    for xml in (Path(pymavlink.__file__).parent / "dialects" / "v20").glob("*.xml"):
        theirs = {int(m.get("id")) for m in ET.parse(xml).getroot().iter("message")}
        assert not ours & theirs, xml.name


def test_reused_common_messages_exist_in_the_bindings():
    d = firmware_proto.dialect()
    for name in REUSED_FROM_COMMON:
        assert hasattr(d, f"MAVLINK_MSG_ID_{name}"), name
    assert d.MAVLINK_MSG_ID_ENV_IDENTIFICATION == 44000


def test_generated_bindings_match_the_xml(tmp_path):
    """Fails when the cached bindings are stale or were edited: regenerate and compare."""
    cached = firmware_proto.generated_path()
    firmware_proto.dialect()
    fresh = firmware_proto.generate_python(tmp_path / "envid.py")
    assert cached.read_text() == fresh.read_text()
    assert firmware_proto.dialect().__file__ == str(cached)


def test_the_cache_key_follows_the_xml(tmp_path, monkeypatch):
    changed = tmp_path / "envid.xml"
    changed.write_text(firmware_proto.XML_PATH.read_text().replace("<version>3</version>",
                                                                   "<version>4</version>"))
    before = firmware_proto.xml_hash()
    monkeypatch.setattr(firmware_proto, "XML_PATH", changed)
    assert firmware_proto.xml_hash() != before


def test_generated_code_is_not_in_the_checkout():
    repo = Path(firmware_proto.__file__).parent
    assert not list(repo.glob("*.py"))[1:], "only __init__.py belongs in firmware_proto/"
    assert not firmware_proto.generated_path().is_relative_to(repo.parent)


def test_protocol_doc_names_every_message_and_field():
    doc = (Path(firmware_proto.__file__).parent / "PROTOCOL.md").read_text()
    for message in own_messages():
        assert message.get("name") in doc and message.get("id") in doc
        for f in message.findall("field"):
            assert f"`{f.get('name')}`" in doc, f"{message.get('name')}.{f.get('name')}"
    for name in REUSED_FROM_COMMON:
        assert name in doc


def test_an_empty_database_is_undefined_in_the_code_on_the_wire_and_in_the_docs():
    """An empty database answers UNDEFINED (reason empty-database, confidence 0): what the agent
    sends, what the dialect's enum and PROTOCOL.md say (the dialect once said UNKNOWN)."""
    from agent.method.identify import MapIndex, identify
    from agent.models.landmark_map import LandmarkMap
    from drivers import mavlink_codec as mc

    current = LandmarkMap.isotropic(["A", "B", "C"], [[0, 0], [1, 0], [0, 1]], 0.05)
    estimate = identify(current, MapIndex.from_maps([]))
    assert (estimate.state, estimate.reason, estimate.confidence) == ("undefined", "empty-database", 0.0)
    d = firmware_proto.dialect()
    msg = mc.encode_estimate(d.MAVLink(None), estimate, 1_000, 3, 0)
    assert msg.state == d.ENV_ID_STATE_UNDEFINED and mc.decode_estimate(msg).state == "undefined"
    entries = {e.get("name"): e.findtext("description") for e in
               ET.parse(firmware_proto.XML_PATH).getroot().findall("./enums/enum[@name='ENV_ID_STATE']/entry")}
    assert "database is empty" in entries["ENV_ID_STATE_UNDEFINED"]
    assert "empty" not in entries["ENV_ID_STATE_UNKNOWN"]
    protocol = (Path(firmware_proto.__file__).parent / "PROTOCOL.md").read_text(encoding="utf-8")
    states = protocol[protocol.index("- `state` (ENV_ID_STATE)"):protocol.index("1 UNKNOWN")]
    assert "empty database" in states and "`empty-database`" in states


def test_the_generated_module_is_compiled_even_where_bytecode_writing_is_off(tmp_path, monkeypatch):
    """The bytecode file beside the generated module is one the import accepts: this Python's
    magic number, and the source's modification time and size (pyc header, PEP 552)."""
    import importlib.util
    import struct
    import sys

    monkeypatch.setattr(sys, "dont_write_bytecode", True)
    source = firmware_proto.generate_python(tmp_path / "envid.py")
    firmware_proto.compile_generated(source)
    header = Path(importlib.util.cache_from_source(str(source))).read_bytes()[:16]
    magic, flags, mtime, size = struct.unpack("<4sIII", header)
    stat = source.stat()
    assert (magic, flags, mtime, size) == (importlib.util.MAGIC_NUMBER, 0, int(stat.st_mtime) & 0xFFFFFFFF,
                                           stat.st_size & 0xFFFFFFFF)


def test_a_cache_folder_that_cannot_be_written_only_costs_time(tmp_path, monkeypatch):
    import py_compile

    def refuse(*args, **kwargs):
        raise PermissionError("read-only cache folder")

    source = firmware_proto.generate_python(tmp_path / "envid.py")
    monkeypatch.setattr(py_compile, "compile", refuse)
    firmware_proto.compile_generated(source)  # no error
    assert not Path(tmp_path / "__pycache__").exists()
