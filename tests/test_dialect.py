"""The SM2P MAVLink dialect: ids free in pymavlink's all.xml, documented fields, cached generation,
the connection helper and the fast packer."""
from __future__ import annotations

import math
import os
import re
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import pymavlink
import pytest

from companion import mavlink as dialect
from scenarios.helicopter import Action
from companion.mavlink import generate
from companion.mavlink.fastpack import FastPacker
from companion.mavlink.signing import sign_outgoing

ALL_XML = Path(pymavlink.__file__).parent / "dialects" / "v20" / "all.xml"
REPO = Path(__file__).resolve().parents[1]


def _all_definitions():
    """Message ids, message names and enum names of all.xml and everything it includes."""
    from companion.mavlink.generate import _include_closure

    ids, names, enums = {}, set(), set()
    for path in (ALL_XML, *_include_closure(ALL_XML)):
        root = ET.parse(path).getroot()
        for m in root.iter("message"):
            ids[int(m.get("id"))] = m.get("name")
            names.add(m.get("name"))
        for e in root.iter("enum"):
            enums.add(e.get("name"))
    return ids, names, enums


def _ours():
    return ET.parse(dialect.XML_PATH).getroot()


def test_message_ids_are_private_and_free_in_all_xml():
    ids, names, enums = _all_definitions()
    root = _ours()
    messages = list(root.iter("message"))
    assert len(messages) == 3
    for m in messages:
        mid = int(m.get("id"))
        assert mid in dialect.PRIVATE_ID_RANGE
        assert mid not in ids, f"{m.get('name')} id {mid} clashes with {ids.get(mid)}"
        assert m.get("name") not in names
    for e in root.iter("enum"):
        assert e.get("name") not in enums
    assert {int(m.get("id")) for m in messages} == {dialect.MSG_ID_ADVICE, dialect.MSG_ID_CLOUD_CEILING,
                                                    dialect.MSG_ID_PILOT_REPORT}


def test_every_field_and_enum_entry_is_documented_with_units_where_physical():
    root = _ours()
    physical = re.compile(r"(lat|lon|alt|yaw|speed|fuel|std|_ms|ceiling)")
    for m in root.iter("message"):
        assert (m.findtext("description") or "").strip(), m.get("name")
        for f in m.iter("field"):
            assert len((f.text or "").strip()) > 10, f"{m.get('name')}.{f.get('name')} undocumented"
            if physical.search(f.get("name")) and f.get("name") not in ("step",):
                assert f.get("units"), f"{m.get('name')}.{f.get('name')} has no units"
    for e in root.iter("entry"):
        assert (e.findtext("description") or "").strip(), e.get("name")


def test_pilot_action_enum_equals_the_model_actions():
    mav = dialect.mavlink()
    for a in Action:
        assert getattr(mav, f"SM2P_PILOT_ACTION_{a.name}") == int(a)
    assert mav.SM2P_PILOT_ACTION_NONE == 255


def test_module_is_generated_into_the_cache_not_the_package_or_site_packages():
    mod = dialect.mavlink()
    path = Path(mod.__file__).resolve()
    site = Path(pymavlink.__file__).resolve().parents[1]
    assert site not in path.parents
    assert REPO not in path.parents
    assert path.parent == (Path(os.environ["SM2P_CACHE_DIR"]) / "mavlink").resolve()
    assert not list(path.parent.glob("*.tmp"))


def test_changed_xml_regenerates_under_a_new_hash(tmp_path, monkeypatch):
    monkeypatch.setenv("SM2P_CACHE_DIR", str(tmp_path / "cache"))
    xml = tmp_path / "sm2p.xml"
    shutil.copy(dialect.XML_PATH, xml)
    first = generate.module_path(xml)
    text = xml.read_text().replace('<message id="27702" name="SM2P_PILOT_REPORT">',
                                   '<message id="27703" name="SM2P_PILOT_REPORT">')
    xml.write_text(text)
    second = generate.module_path(xml)
    assert first != second
    mod = generate.load(xml)
    assert mod.MAVLINK_MSG_ID_SM2P_PILOT_REPORT == 27703
    assert Path(mod.__file__) == second and second.exists()


def test_invalid_xml_is_a_dialect_error_and_leaves_no_module(tmp_path, monkeypatch):
    monkeypatch.setenv("SM2P_CACHE_DIR", str(tmp_path / "cache"))
    xml = tmp_path / "sm2p.xml"
    broken = dialect.XML_PATH.read_text().replace('type="uint32_t" name="step"', 'type="uint33_t" name="step"')
    xml.write_text(broken)
    with pytest.raises(dialect.DialectError):
        generate.load(xml)
    assert not generate.module_path(xml).exists()


def test_advice_roundtrip_through_a_connection_pair():
    """The connection helper speaks the dialect both ways over loopback UDP."""
    server = dialect.connection("udpin:127.0.0.1:0", source_system=1, source_component=1)
    port = server.port.getsockname()[1]
    client = dialect.connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=191)
    try:
        client.mav.sm2p_advice_send(5000, 1, 2, 1, 7, 426800000, 93020000, 300.0, -412.5, 426810000, 93030000,
                                    250.0, 1.5, 30.0, 90.0, 12.0, 8.0, 480.5, 1000, 12, 3400, 9, 410.0, 1, 9)
        msg = server.recv_match(type="SM2P_ADVICE", blocking=True, timeout=3)
        assert msg is not None
        assert (msg.step, msg.suggested_action, msg.mission_target_id, msg.flags) == (1, 2, 7, 9)
        assert msg.get_srcComponent() == 191
        assert math.isclose(msg.expected_value, -412.5)
        assert msg.get_header().mlen > 0 and msg.get_msgbuf()[0] == 0xFD  # MAVLink 2
        assert msg.policy_version == 0              # the extension, absent from the call: zero
        client.mav.sm2p_advice_send(5000, 2, 2, 1, 7, 426800000, 93020000, 300.0, -412.5, 426810000, 93030000,
                                    250.0, 1.5, 30.0, 90.0, 12.0, 8.0, 480.5, 1000, 12, 3400, 9, 410.0, 1, 9, 4)
        msg = server.recv_match(type="SM2P_ADVICE", blocking=True, timeout=3)
        assert (msg.step, msg.flags, msg.policy_version) == (2, 9, 4)
    finally:
        client.close()
        server.close()


@pytest.mark.parametrize("name,fields", [
    ("GLOBAL_POSITION_INT", (12345, 426800000, 93020000, 150000, 134000, -120, 3300, 5, 35999)),
    ("ATTITUDE", (5000, 0.0, 0.0, -3.1, 0.0, 0.0, 0.05)),
    ("HEARTBEAT", (4, 0, 193, 0, 4, 3)),
    ("SYS_STATUS", (2097199, 2097199, 2097199, 0, 65535, -1, 93, 0, 7, 0, 0, 0, 0, 0, 0, 0)),
    ("GPS_RAW_INT", (1_700_000_000_000_000, 3, 426800000, 93020000, 150000, 100, 100, 3300, 9000, 12, 0,
                     10000, 10000, 0, 0, 0)),
    ("SYSTEM_TIME", (1_700_000_000_000_000, 5000)),
    ("EXTENDED_SYS_STATE", (0, 2)),
    ("SM2P_PILOT_REPORT", (5000, 1, 2, 255, 0xFFFFFFFF, 0, 1)),
    ("SM2P_PILOT_REPORT", (0, 0, 0, 0, 0, 0, 0)),  # all zeros: truncated to one payload byte
])
def test_fast_packer_is_byte_exact(name, fields):
    mod = dialect.mavlink()
    cls = getattr(mod, f"MAVLink_{name.lower()}_message")
    mav = mod.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.seq = 77
    expected = getattr(mav, f"{name.lower()}_encode")(*fields).pack(mav)
    assert FastPacker(mod, cls, 1, 1).pack(77, *fields) == expected
    # Signed: the same key, link id and timestamp give pymavlink's signed frame, byte for byte.
    signer = mod.MAVLink(None, srcSystem=1, srcComponent=1)
    sign_outgoing(signer, b"k" * 32, link_id=3)
    sign_outgoing(mav, b"k" * 32, link_id=3)
    mav.signing.timestamp = signer.signing.timestamp = 123_456_789
    mav.seq = 77
    expected = getattr(mav, f"{name.lower()}_encode")(*fields).pack(mav)
    got = FastPacker(mod, cls, 1, 1, signer=signer).pack(77, *fields)
    assert got == expected and signer.signing.timestamp == mav.signing.timestamp


def test_fast_packer_refuses_array_messages():
    mod = dialect.mavlink()
    with pytest.raises(ValueError):
        FastPacker(mod, mod.MAVLink_home_position_message, 1, 1)


def test_a_corrupt_or_stale_compiled_dialect_is_compiled_again(tmp_path):
    """The generated module's compiled copy is only a shortcut: garbage, a wrong key or a missing file
    all give the code of the source itself."""
    src = tmp_path / "m.py"
    src.write_text("VALUE = 41 + 1\n")
    compiled = src.with_suffix(".code")

    def value(code) -> int:
        ns: dict = {}
        exec(code, ns)
        return ns["VALUE"]

    assert value(generate._code(src)) == 42 and compiled.exists()    # compiled and stored
    assert generate._read_compiled(compiled, b"another key\n") is None
    stat = src.stat()
    key = generate.importlib.util.MAGIC_NUMBER + f"{stat.st_size}:{stat.st_mtime_ns}\n".encode()
    compiled.write_bytes(key + b"\x00garbage")
    assert generate._read_compiled(compiled, key) is None
    assert value(generate._code(src)) == 42                           # recompiled from the source
    assert generate._read_compiled(compiled, key) is not None
    compiled.unlink()
    assert generate._read_compiled(compiled, key) is None


def test_the_mavlink_layer_keeps_its_module_in_the_project_cache(tmp_path, monkeypatch):
    """The layer reads the cache root itself (it imports nothing else of ours): the same directory as
    the world model's cache, with and without $SM2P_CACHE_DIR."""
    from scenarios.cache import cache_dir

    monkeypatch.setenv("SM2P_CACHE_DIR", str(tmp_path / "c"))
    assert generate.cache_root() == cache_dir() == tmp_path / "c"
    assert generate.module_path().parent == tmp_path / "c" / "mavlink"
    monkeypatch.delenv("SM2P_CACHE_DIR")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert generate.cache_root() == cache_dir() == tmp_path / "home" / ".cache" / "sm2p"


def test_a_bad_endpoint_is_the_layers_own_error_and_one_line_from_sm2p(capsys, tmp_path):
    from companion.cli import main
    from companion.mavlink.links import parse_endpoint

    with pytest.raises(dialect.InputError, match="--connect udpin:127.0.0.1:70000: port must be 0..65535"):
        parse_endpoint("udpin:127.0.0.1:70000", "--connect")
    assert main(["companion", "--connect", "udpin:127.0.0.1:70000", "--out-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "port must be 0..65535" in err[0] and "Traceback" not in err[0]


def test_every_enum_value_we_use_is_common_xml_s():
    """companion/mavlink/enums.py reads the generated module; here the values come from the XML."""
    from companion.mavlink import enums
    from companion.mavlink.generate import _include_closure

    common = Path(pymavlink.__file__).parent / "dialects" / "v20" / "common.xml"
    entries, messages = {}, {}
    for path in (common, *_include_closure(common)):
        root = ET.parse(path).getroot()
        for enum in root.iter("enum"):
            value = -1
            for entry in enum.iter("entry"):
                value = int(entry.get("value"), 0) if entry.get("value") is not None else value + 1
                entries[entry.get("name")] = value
        messages.update({m.get("name"): int(m.get("id")) for m in root.iter("message")})
    names = [n for n in dir(enums) if n.isupper()]
    assert len(names) >= 30
    for name in names:
        if name.startswith("MSG_ID_"):
            assert getattr(enums, name) == messages[name[len("MSG_ID_"):]], name
        else:
            assert getattr(enums, name) == entries[name], name
    assert enums.MAV_CMD_SET_MESSAGE_INTERVAL == 511 and enums.MAV_STATE_CRITICAL == 5  # by hand, from the spec


class _Encoder:
    def command_ack_encode(self, command, result, progress, param2, target_system, target_component):
        return ("ACK", command, result, target_system, target_component)


class _Command:
    def __init__(self, command, system=7, component=190):
        self.command, self.param1 = command, 0.0
        self._src = (system, component)

    def get_srcSystem(self):  # noqa: N802 - pymavlink's name
        return self._src[0]

    def get_srcComponent(self):  # noqa: N802
        return self._src[1]


def test_the_command_server_acks_once_then_sends_what_was_asked():
    from companion.mavlink.command_server import CommandReply, CommandServer
    from companion.mavlink.enums import MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_RESULT_UNSUPPORTED

    sent = []
    server = CommandServer(_Encoder(), sent.append, {
        512: lambda msg: CommandReply(MAV_RESULT_ACCEPTED, lambda: sent.append("the message")),
        511: lambda msg: CommandReply(MAV_RESULT_DENIED)})
    assert server.handle(_Command(512)) == MAV_RESULT_ACCEPTED
    assert sent == [("ACK", 512, 0, 7, 190), "the message"]          # the ACK first, to its sender
    sent.clear()
    assert server.handle(_Command(511, system=3, component=1)) == MAV_RESULT_DENIED
    assert sent == [("ACK", 511, 2, 3, 1)]
    sent.clear()
    assert server.handle(_Command(400)) == MAV_RESULT_UNSUPPORTED == 3   # no handler: unsupported, nothing else
    assert sent == [("ACK", 400, 3, 7, 190)]
