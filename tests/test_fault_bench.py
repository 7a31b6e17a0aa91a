"""How `sm2p bench faults` counts (companion/fault_measure.py, fault_matrix.py, bench_faults.py), against
hand-made records whose answers are known: gaps, the fault's own epochs and the missed ones, a tlog
read to its last complete record, the wire faults' own arithmetic, the schedule."""
from __future__ import annotations

import struct

import numpy as np
import pytest

from companion import mavlink as dialect
from companion.bench_faults import check_args, fault_steps, schedule
from companion.fault_flight import Record
from companion.fault_matrix import DuplicateReorder, GarbageBytes, Silence, WorkerHangs, matrix
from companion.fault_measure import TlogFollower, epochs, max_gap
from scenarios.errors import UserError


def test_heartbeat_gap_counts_the_beat_before_the_window_and_a_silence_at_its_end():
    beats = [(t, 4) for t in (0.0, 1.0, 2.0, 5.5, 6.5)]
    assert max_gap(beats, 1.5, 6.6) == pytest.approx(3.5)          # 2.0 -> 5.5, the 1.0 before counts
    assert max_gap(beats, 1.5, 9.0) == pytest.approx(3.5)          # 6.5 -> 9.0 is 2.5
    assert max_gap(beats, 0.0, 12.0) == pytest.approx(5.5)         # nothing after 6.5
    assert max_gap([], 0.0, 1.0) == float("inf")


class _Advice:
    def __init__(self, step):
        self.step, self.flags, self.mean_lat, self.mean_lon, self.mean_alt = step, 0, 0, 0, 0.0


def _record(steps, sent, usable, quiet, advised):
    r = Record()
    for k in steps:
        r.step_start[(0, k)] = float(k)
    r.obs_sent.update({(0, k): t for k, t in sent.items()})
    r.obs_usable.update({(0, k): u for k, u in usable.items()})
    r.quiet.update((0, k) for k in quiet)
    r.advice.update({(0, k): (t, _Advice(k)) for k, t in advised.items()})
    return r


def test_an_epoch_is_the_faults_own_only_when_the_fault_kept_its_fix_away():
    """Steps 0-7 of 1 s. 1-2: the vehicle silent, no fix (the fault's). 3: silent early on, its fix late
    (the fault's). 4: a NaN fix (the fault's). 5: up the whole step, no fix because nobody asked (missed).
    6: advised after the next step began (missed). 0 and 7: advised in time."""
    r = _record(range(9), sent={0: 0.0, 3: 3.8, 4: 4.0, 6: 6.0, 7: 7.0},
                usable={0: True, 3: True, 4: False, 6: True, 7: True}, quiet=(1, 2, 3),
                advised={0: 0.05, 6: 7.2, 7: 7.1})
    out = epochs(r, 0.0, 8.0, 1.0, t_stop=5.0)
    assert out["epochs"] == 8 and out["blanked_epochs"] == 4
    assert out["advice_missed_epochs"] == 2 and out["missed_steps"] == [5, 6]


def test_the_tlog_is_read_to_its_last_complete_record_and_a_bad_one_is_counted(tmp_path):
    mav = dialect.mavlink().MAVLink(None, srcSystem=42, srcComponent=191)
    beat = mav.heartbeat_encode(18, 8, 0, 0, 4).pack(mav)
    text = mav.statustext_encode(4, b"SM2P: hello", 0, 0).pack(mav)
    stamp = struct.Struct(">Q").pack
    path = tmp_path / "c.tlog"
    broken = bytearray(text)
    broken[-1] ^= 0xFF                                               # its CRC no longer matches
    path.write_bytes(stamp(1_000_000) + beat + stamp(2_000_000) + bytes(broken) + stamp(3_000_000) + beat[:5])
    log = TlogFollower(path)
    log.read_new()
    assert log.records == 2 and log.bad == 1 and log.tail_bytes() == 8 + 5      # the torn one waits
    assert log.beats_sent == [(1.0, 0)]
    assert log.intact_within(0.5, 1.5) and not log.intact_within(0.5, 2.5) and not log.intact_within(4, 5)
    with open(path, "ab") as fh:
        fh.write(beat[5:])
    log.read_new()
    assert log.records == 3 and log.tail_bytes() == 0 and [t for t, _ in log.beats_sent] == [1.0, 3.0]


def test_garbage_makes_its_fraction_of_the_bytes_and_leaves_the_frames_whole():
    g = GarbageBytes(np.random.default_rng(0), 0.2)
    frame = bytes(range(40))
    for _ in range(2000):
        (out,) = g.rewrite(frame)
        assert out.endswith(frame)
    assert g.garbage / g.total == pytest.approx(0.2, abs=0.01)


def test_duplicated_frames_all_come_out_twice_in_another_order():
    d = DuplicateReorder(np.random.default_rng(0), hold=3)
    frames = [bytes([k]) * 10 for k in range(6)]
    out = []
    for f in frames:
        assert d.rewrite(f) == []
        out += d.release()
    out += d.release() + d.release() + d.release()
    assert sorted(out) == sorted(frames * 2) and out != [f for f in frames for _ in (0, 1)]


def test_the_schedule_plays_the_faults_back_to_back_with_their_recovery():
    faults = [Silence(), WorkerHangs()]                       # 10 s and 4 s
    assert [fault_steps(f, 5.0) for f in faults] == [10, 4]
    assert [s for s, _ in schedule(faults, 14, 5.0, 4)] == [14, 28]
    assert [s for s, _ in schedule(faults, 14, 1.0, 4)] == [14, 20]      # 10 s at 5 s a step: 2 steps
    assert [f.name for f in matrix()][-1] == "autopilot_reboot"       # it restarts the clock: last
    assert len({f.name for f in matrix()}) == 11


def test_a_budget_that_cannot_fit_the_window_is_a_usage_error():
    class Args:
        speedup, budget = 20.0, 0.4
    with pytest.raises(UserError, match="--budget 0.4"):
        check_args(Args())


def test_flood_lateness_discounts_the_planning_an_advice_waits_for_by_design():
    """Steps 0-5, the flood over steps 2-3. Step 3 started a fresh tree (400 ms planned after its
    observation): its 430 ms latency is 30 ms of lateness, step 2's 90 ms is 90; outside the flood the
    latenesses are 20, 30, 120 - 100 (a top-up) = 20 and 40, median 25: late by 90 - 25 = 65 ms, the
    worst step 2. Without the discount step 3 would count 430 - 35 = 395 ms late."""
    from companion.bench import _flood_figures

    lat = {0: 20.0, 1: 30.0, 2: 90.0, 3: 430.0, 4: 120.0, 5: 40.0}
    sent = {k: 10.0 + k for k in lat}
    flood = {"t_first": 11.5, "t_last": 13.5, "rate_achieved": 10000.0, "frames_sent": 20000}
    figures, outside = _flood_figures(lat, sent, flood, {"3": 400.0, "4": 100.0})
    assert sorted(outside) == [0, 1, 4, 5]
    assert figures["flood_steps"] == 2 and figures["flood_worst_step"] == 2
    assert figures["flood_advice_late_ms"] == 65.0 and figures["flood_advice_latency_ms_max"] == 430.0
    plain, _ = _flood_figures(lat, sent, flood, {})
    assert plain["flood_advice_late_ms"] == 430.0 - 35.0 and plain["flood_worst_step"] == 3
