"""A victim has one name everywhere: the companion names it as the ground station shows the mission plan
(the item's number, and the victim's own number when the item carries it), never by upload order.
The defect this pins: in scenario 3 the SITL boarded "Victim #2" while the companion called the same
pick-up "Victim #1" (the first victim it was sent)."""
from __future__ import annotations

import json

from companion import mavlink as dialect
from companion_support import FakeAutopilot, running_companion
from sim_bridge.mission_control import MissionControl
from companion.mavlink.plan_items import decode_victims, victim_items, victim_label
from test_sitl_support import world


def test_mission_controls_plan_carries_each_victims_own_number():
    w = world("3")
    mc = MissionControl(w, dialect.mavlink().MAVLink(None), lambda msg: None)
    mc.announced = [v for v in w.victims if v.announced_step == 0]
    first = decode_victims(mc._mission())
    assert [victim_label(v) for v in first] == ["Victim #2 (item 0)"]        # not "Victim #1"
    mc.announced = list(w.victims)                                           # Victim #3 at step 20
    both = decode_victims(mc._mission())
    assert [victim_label(v) for v in both] == ["Victim #2 (item 0)", "Victim #3 (item 1)"]
    # The same items as a ground station's file (QGC WPL 110, what `wp load` reads) keep the number.
    assert [it.param3 for it in mc._mission()] == [2.0, 3.0]


def test_an_item_without_a_number_is_named_by_its_item_number():
    items = victim_items([(42.732068, 9.363066, 160.0), (42.688724, 9.384275, 400.0, None)])
    assert [victim_label(v) for v in decode_victims(items)] == ["item 0", "item 1"]
    # param3 that is not a whole positive number is not a victim number.
    odd = victim_items([(42.732068, 9.363066, 160.0, 2.5)])
    assert [victim_label(v) for v in decode_victims(odd)] == ["item 0"]


def test_the_advice_and_the_summary_name_the_victim_as_the_ground_station_does(tmp_path):
    w3 = world("3")
    with running_companion(tmp_path, w3) as (session, port):
        ap = FakeAutopilot(port, w3)
        try:
            ap.ready()                          # scenario 3's step-0 victim: "Victim #2", item 0
            advice = ap.fly_straight(2)
            ap.pump(1.0)                        # the advice's STATUSTEXT follows it
            texts = [m.text for m in ap.received if m.get_type() == "STATUSTEXT"]
        finally:
            ap.close()
    assert all(a.mission_target_id == 65535 or a.mission_action != 2 for a in advice)
    advice_texts = [t for t in texts if t.startswith("k0 ") or t.startswith("k1 ")]
    assert advice_texts and all("Victim #2 (item 0)" in t for t in advice_texts), advice_texts
    assert not any("Victim #1" in t for t in texts)
    summary = json.loads((tmp_path / "companion.json").read_text())
    assert summary["victims"] == ["Victim #2 (item 0)"]
    assert summary["victim_chosen"] == "Victim #2 (item 0)"


def test_a_plain_upload_is_named_by_item_number(tmp_path):
    """A ground station's own `wp` upload (no victim numbers): the companion says "item N"."""
    w3 = world("3")
    with running_companion(tmp_path, w3) as (session, port):
        ap = FakeAutopilot(port, w3)
        try:
            v = w3.victims[0]
            ap.upload_mission([(v.lat, v.lon, v.elevation)])
            ap.wait("HEARTBEAT", where=lambda m: m.get_srcComponent() == 191)
            advice = ap.fly_straight(1)
            ap.pump(1.0)
            texts = [m.text for m in ap.received if m.get_type() == "STATUSTEXT"]
        finally:
            ap.close()
    assert advice and any(t.startswith("k0 ") and "item 0" in t and "Victim" not in t for t in texts), texts
