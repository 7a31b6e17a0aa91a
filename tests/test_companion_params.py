"""The companion's settings over the parameter protocol, and its health in standard messages, at message
level against a scripted autopilot: PARAM_REQUEST_LIST / _READ / PARAM_SET -> PARAM_VALUE, a change
taking effect at the next step, invalid values refused with the old value and a STATUSTEXT saying why,
signing; NAMED_VALUE_FLOAT equal to the advice's fields, ONBOARD_COMPUTER_STATUS, STATUSTEXT severities
and MAVLink 2 chunks."""
from __future__ import annotations

import math
import time

import pytest

from companion import mavlink as dialect

from companion.link import CompanionLink, LinkConfig
from companion.params import BY_NAME, SPECS, readme_table
from companion_support import FakeAutopilot, running_companion
from companion.mavlink.signing import sign_outgoing
from test_sitl_support import world

KEY = bytes(range(32))


@pytest.fixture
def w1():
    return world("1")


def _step(ap, k: int):
    """Step k's observation of a straight flight from the start; the companion's advice for it."""
    s = ap.world.start_state
    n, e, alt, yaw = (float(x) for x in s[:4])
    d = 50.0 * 5.0 * k
    ap.position(k, n + d * math.cos(yaw), e + d * math.sin(yaw), alt, yaw)
    return ap.wait("SM2P_ADVICE", timeout=90.0, where=lambda m: m.step == k)


def _param_values(ap, seconds: float = 2.0) -> dict:
    out = {}
    for m in ap.pump(seconds):
        if m.get_type() == "PARAM_VALUE" and m.get_srcComponent() == 191:
            out[m.param_id] = m
    return out


def _find(ap, kind: str, where, since: int = 0, timeout: float = 5.0):
    """The first `kind` from the companion satisfying `where` received after ap.received[since], already
    received or to come (one datagram can carry several answers)."""
    for m in ap.received[since:]:
        if m.get_type() == kind and where(m):
            return m
    return ap.wait(kind, timeout=timeout, where=where)


def _text(ap, where, timeout: float = 5.0):
    return _find(ap, "STATUSTEXT", where, 0, timeout)


def _set(ap, name: str, value: float, param_type: int | None = None):
    """PARAM_SET; the PARAM_VALUE of that name that answers it."""
    mark = len(ap.received)
    ap.mav.param_set_send(ap.system, 191, name.encode(), value, param_type or BY_NAME[name].type)
    return _find(ap, "PARAM_VALUE", lambda m: m.param_id == name, mark)


def test_parameters_listed_read_set_and_refused(tmp_path, w1):
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            ap.ready()
            _step(ap, 0)
            ap.mav.param_request_list_send(ap.system, 191)
            listed = _param_values(ap)
            # By name and by index, as a ground station reads one.
            mark = len(ap.received)
            ap.mav.param_request_read_send(ap.system, 191, b"SM2P_PARTICLES", -1)
            by_name = _find(ap, "PARAM_VALUE", lambda m: m.param_id == "SM2P_PARTICLES", mark)
            mark = len(ap.received)
            ap.mav.param_request_read_send(ap.system, 191, b"", 0)
            by_index = _find(ap, "PARAM_VALUE", lambda m: m.param_index == 0, mark)
            new = _set(ap, "SM2P_PARTICLES", 500)
            a1 = _step(ap, 1)                                    # the change takes effect at this step
            low = _set(ap, "SM2P_PARTICLES", 5)
            text_low = _text(ap, where=lambda m: "SM2P_PARTICLES" in m.text)
            roadmap = _set(ap, "SM2P_GUIDE", 0)
            text_roadmap = _text(ap, where=lambda m: "SM2P_GUIDE" in m.text)
            none_left = _set(ap, "SM2P_BUDGET", 0.0)            # already 0: fine, episodes rule
            no_budget = _set(ap, "SM2P_EPISODES", 0)
            text_budget = _text(ap, where=lambda m: "no planning budget" in m.text)
            a2 = _step(ap, 2)
            mark = len(ap.received)
            budget = _set(ap, "SM2P_BUDGET", 0.3)               # a time budget: the episode budget goes to 0
            episodes = _find(ap, "PARAM_VALUE", lambda m: m.param_id == "SM2P_EPISODES", mark)
            _step(ap, 3)
            options = session.copilot.options
        finally:
            ap.close()
    assert sorted(listed) == sorted(s.name for s in SPECS)
    for name, m in listed.items():
        assert len(name) <= 16 and name.startswith("SM2P_")
        assert m.param_type == BY_NAME[name].type and m.param_count == len(SPECS)
    assert sorted(m.param_index for m in listed.values()) == list(range(len(SPECS)))
    # The values are the companion's configuration (tests' FAST_PLANNING: 24 episodes, 300 particles,
    # straight lines, the mass region rule, no deviation model).
    values = {k: m.param_value for k, m in listed.items()}
    assert values["SM2P_EPISODES"] == 24 and values["SM2P_BUDGET"] == 0 and values["SM2P_PARTICLES"] == 300
    assert values["SM2P_GUIDE"] == 1 and values["SM2P_REGION"] == 0 and values["SM2P_DEV_MODEL"] == 0
    assert values["SM2P_ADV_RATE"] == 1 and values["SM2P_VERBOSE"] == 6
    assert by_name.param_value == 300 and by_index.param_id == SPECS[0].name
    assert new.param_value == 500 and a1.particles == 500
    # Refused: the old value back, and why in a WARNING.
    assert low.param_value == 500 and text_low.severity == 4 and "outside 50..100000" in text_low.text
    assert roadmap.param_value == 1 and text_roadmap.severity == 4 and "no roadmap loaded" in text_roadmap.text
    assert none_left.param_value == 0
    assert no_budget.param_value == 24 and text_budget.severity == 4
    assert a2.particles == 500
    assert budget.param_value == pytest.approx(0.3) and episodes.param_value == 0
    assert options.budget_s == pytest.approx(0.3) and options.budget_episodes is None
    assert options.belief.num_particles == 500 and options.guide_kind == "straight"
    summary = session.copilot.summary()
    assert summary["config"]["particles"] == 500 and summary["config"]["budget_s"] == pytest.approx(0.3)


def test_verbosity_and_advice_rate_shape_the_statustext(tmp_path, w1):
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            ap.ready()
            advice = {0: _step(ap, 0)}
            ap.received.clear()
            _set(ap, "SM2P_VERBOSE", 5)                  # NOTICE and worse only, from the next step
            for k in (1, 2):
                advice[k] = _step(ap, k)
            ap.pump(0.5)
            quiet = [m for m in ap.received if m.get_type() == "STATUSTEXT"]
            ap.received.clear()
            _set(ap, "SM2P_VERBOSE", 6)
            _set(ap, "SM2P_ADV_RATE", 3)                 # the advice in words every 3rd step
            for k in (3, 4, 5, 6):
                advice[k] = _step(ap, k)
            ap.pump(0.5)
            paced = [m for m in ap.received if m.get_type() == "STATUSTEXT"]
        finally:
            ap.close()
    assert not [m for m in quiet if re_advice(m.text)]                  # no INFO at SM2P_VERBOSE 5
    assert any(m.severity == 5 and "VERBOSE=5" in m.text for m in quiet)  # the change itself: NOTICE
    said = sorted({int(m.text.split()[0][1:]) for m in paced if re_advice(m.text)})
    assert {3, 6} <= set(said) <= {3, 4, 5, 6}
    for k in set(said) - {3, 6}:             # between the 3rd steps only a new action is said
        assert advice[k].suggested_action != advice[k - 1].suggested_action, (k, said)
    assert all(m.severity == 6 for m in paced if re_advice(m.text))


def re_advice(text: str) -> bool:
    import re

    return re.match(r"k\d+ ", text) is not None


def test_health_and_plottable_values_in_standard_messages(tmp_path, w1):
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            ap.ready()
            advice = [_step(ap, k) for k in range(3)]
            ap.pump(0.5)
        finally:
            ap.close()
    got = ap.received
    values = {}
    for m in got:
        if m.get_type() == "NAMED_VALUE_FLOAT" and m.get_srcComponent() == 191:
            values[(m.time_boot_ms, m.name)] = m.value
    for a in advice:
        t = a.time_boot_ms
        assert values[(t, "SM2P_Q")] == pytest.approx(a.expected_value, nan_ok=True)
        assert values[(t, "SM2P_SPRD")] == pytest.approx(a.position_std)
        assert values[(t, "SM2P_ESS")] == pytest.approx(a.effective_sample_size, nan_ok=True)
        assert values[(t, "SM2P_PLMS")] == pytest.approx(a.planning_ms)
    status = [m for m in got if m.get_type() == "ONBOARD_COMPUTER_STATUS" and m.get_srcComponent() == 191]
    assert status, "no ONBOARD_COMPUTER_STATUS"
    with open("/proc/meminfo") as fh:
        total_mib = int(next(line for line in fh if line.startswith("MemTotal")).split()[1]) // 1024
    s = status[0]
    assert s.ram_total == total_mib and 0 < s.ram_usage <= s.ram_total
    assert 0 <= s.cpu_combined[0] <= 100 and s.uptime > 0
    import os

    cores = [c for c in s.cpu_cores if c != 255]
    assert len(cores) == min(os.cpu_count(), 8) and all(0 <= c <= 100 for c in cores)
    texts = [m for m in got if m.get_type() == "STATUSTEXT" and m.get_srcComponent() == 191]
    advice_texts = [m for m in texts if re_advice(m.text)]
    assert advice_texts and all(m.severity == 6 for m in advice_texts)                # advice: INFO
    mission = [m for m in texts if m.text.startswith("SM2P: mission k0")]
    assert mission and mission[0].severity == 5 and "Victim #1 (item 0)" in mission[0].text   # NOTICE


def test_long_texts_follow_the_mavlink_chunk_rules():
    from companion.report.flightlog import _reassemble

    link = CompanionLink(None, LinkConfig(endpoints=("udpin:127.0.0.1:0",)))
    try:
        for length in (49, 50, 51, 100, 120):
            text = "".join(chr(ord("a") + i % 26) for i in range(length))
            msgs = link._statustexts(4, text)
            raw = [m.text.encode() if isinstance(m.text, str) else m.text for m in msgs]
            if length <= 50:
                assert len(msgs) == 1 and msgs[0].id == 0
                continue
            ids = {m.id for m in msgs}
            assert len(ids) == 1 and ids != {0}
            assert [m.chunk_seq for m in msgs] == list(range(len(msgs)))
            assert all(len(r) == 50 for r in raw[:-1]) and len(raw[-1]) < 50           # a short last chunk
            assert len(msgs) == length // 50 + 1
            assert "".join(r.decode() for r in raw) == text
            # The report reads them back whole.
            chunks = {}
            whole = [t for t in (_reassemble(_Packed(m), (1, 191), chunks) for m in msgs) if t is not None]
            assert whole == [text]
        link.verbosity = 3
        assert link._statustexts(4, "a warning") == [] and len(link._statustexts(2, "a fault")) == 1
    finally:
        link.router.close()


class _Packed:
    """A STATUSTEXT as a receiver decodes it (the text padded to 50 bytes with NULs)."""

    def __init__(self, m):
        raw = m.text.encode() if isinstance(m.text, str) else m.text
        self.text, self.id, self.chunk_seq, self.severity = raw.ljust(50, b"\0"), m.id, m.chunk_seq, m.severity


def test_unsigned_or_badly_signed_param_set_is_refused(tmp_path, w1):
    with running_companion(tmp_path, w1, signing_key=KEY) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            sign_outgoing(ap.mav, KEY)
            ap.ready()
            _step(ap, 0)
            ap.mav.signing.sign_outgoing = False                     # unsigned
            ap.mav.param_set_send(ap.system, 191, b"SM2P_PARTICLES", 400, 6)
            wrong = dialect.mavlink().MAVLink(ap.conn, srcSystem=ap.system, srcComponent=1, use_native=False)
            sign_outgoing(wrong, bytes(32))                          # signed with the wrong key
            wrong.param_set_send(ap.system, 191, b"SM2P_PARTICLES", 450, 6)
            ap.mav.param_request_list_send(ap.system, 191)           # reading needs no signature
            unsigned = _param_values(ap, 2.5)
            warning = _text(ap, where=lambda m: "unsigned or badly signed" in m.text)
            sign_outgoing(ap.mav, KEY)
            good = _set(ap, "SM2P_PARTICLES", 480)
        finally:
            ap.close()
    assert unsigned["SM2P_PARTICLES"].param_value == 300              # neither set was applied
    assert session.link.router.stats["rx_signature_refused"] >= 2
    assert warning.severity == 4 and "PARAM_SET" in warning.text
    assert good.param_value == 480


def test_the_readme_documents_every_parameter():
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert readme_table() in readme
