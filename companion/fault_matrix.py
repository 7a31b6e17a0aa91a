"""The faults of `sm2p bench faults` (issue 11's fault matrix), each played on the bench vehicle's link
for a while: `start(bench)`, `tick(bench)` on every pass of the bench loop, `stop(bench)`, then `facts(bench)`
-- what the fault's own check found (a refused upload's result, the victims the companion kept ...).

A fault that keeps observations from the companion marks their steps (the bench vehicle does, for a
step without a sound fix): those epochs are the fault's own, the others must all be advised.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import numpy as np

from companion.scripted_autopilot import ScriptedAutopilot
from companion.mavlink.mission_protocol import MISSION, PlanUploader
from companion.mavlink.plan_items import victim_items
from companion.mavlink.enums import MAV_CMD_REQUEST_MESSAGE

INT32_MAX = 2**31 - 1
MSG_SM2P_ADVICE = 27700


class Fault:
    name = "fault"
    seconds = 10.0            # wall seconds the fault is active
    worker_fault = None       # text for SM2P_INJECT_WORKER_FAULT, given the step it starts at

    def start(self, bench) -> None:
        return None

    def tick(self, bench) -> None:
        return None

    def stop(self, bench) -> None:
        return None

    def facts(self, bench) -> dict:
        return {}


class Silence(Fault):
    name = "telemetry_silence_10s"

    def start(self, bench) -> None:
        bench.vehicle.silent = True

    def stop(self, bench) -> None:
        bench.vehicle.silent = False


class GarbageBytes:
    """A wire fault: random bytes before each frame, so that `fraction` of all bytes sent are garbage."""

    def __init__(self, rng: np.random.Generator, fraction: float) -> None:
        self.rng, self.ratio = rng, fraction / (1.0 - fraction)
        self.garbage = self.total = 0

    def rewrite(self, buf: bytes) -> list[bytes]:
        n = int(self.rng.poisson(self.ratio * len(buf)))
        junk = self.rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        self.garbage += n
        self.total += n + len(buf)
        return [junk + buf]

    def release(self) -> list[bytes]:
        return []


class Garbage(Fault):
    name = "garbage_bytes_20pct"

    def start(self, bench) -> None:
        self.wire = GarbageBytes(np.random.default_rng(11), 0.2)
        bench.vehicle.ap.wire.fault = self.wire

    def stop(self, bench) -> None:
        bench.vehicle.ap.wire.fault = None

    def facts(self, bench) -> dict:
        return {"garbage_byte_fraction": round(self.wire.garbage / max(self.wire.total, 1), 3)}


class BadFixes(Fault):
    """Two steps each of: unknown (INT32_MAX) position with a NaN ATTITUDE yaw; an absurd fix (100 km up,
    or heading 400 deg); a teleported fix (a sound-looking position 5 km away). Their epochs are the
    fault's own; what counts is that the companion names them and its belief comes back."""

    name = "nan_absurd_teleporting_fixes"
    seconds = 6.0

    def start(self, bench) -> None:
        # The step under way has had its fix; the next six are the fault's, two of each kind.
        self.first = bench.vehicle.step + 1
        self.kinds = []
        bench.vehicle.fix_fault = self._rewrite

    def _rewrite(self, vehicle, fields: dict) -> tuple[dict, bool]:
        third = (vehicle.step - self.first) / 2.0
        f = dict(fields)
        if third < 1.0:
            f.update(lat=INT32_MAX, lon=INT32_MAX, alt=INT32_MAX, relative_alt=INT32_MAX)
            kind, sound = "nan", False
            vehicle.ap.mav.attitude_send(f["time_boot_ms"], math.nan, math.nan, math.nan, 0.0, 0.0, 0.0)
        elif third < 2.0:
            # 100 km up with a sound heading, or a heading of 400 deg, sample by sample
            f.update(alt=100_000_000) if len(self.kinds) % 2 == 0 else f.update(hdg=40_000)
            kind, sound = "absurd", False
        else:
            lat, lon = vehicle.world.frame.to_geodetic(*_teleported(vehicle))
            f.update(lat=int(round(float(lat) * 1e7)), lon=int(round(float(lon) * 1e7)))
            kind, sound = "teleport", False      # looks sound, but it is the fault's: the companion may refuse it
        self.kinds.append(kind)
        return f, sound

    def stop(self, bench) -> None:
        bench.vehicle.fix_fault = None

    def facts(self, bench) -> dict:
        return {"fixes": {k: self.kinds.count(k) for k in ("nan", "absurd", "teleport")}}


def _teleported(vehicle) -> tuple[float, float]:
    n, e = (float(x) for x in vehicle._obs[:2])
    return n + 3000.0, e + 4000.0


class DuplicateReorder:
    """A wire fault: every frame twice, and the frames of up to `hold` loop passes released shuffled."""

    def __init__(self, rng: np.random.Generator, hold: int = 3) -> None:
        self.rng, self.hold = rng, hold
        self.held: list[bytes] = []
        self.passes = 0
        self.frames = 0

    def rewrite(self, buf: bytes) -> list[bytes]:
        self.held += [buf, buf]
        self.frames += 1
        return []

    def release(self) -> list[bytes]:
        self.passes += 1
        if self.passes % self.hold and len(self.held) < 64:
            return []
        out, self.held = self.held, []
        return [out[i] for i in self.rng.permutation(len(out))]


class DuplicateReordered(Fault):
    name = "duplicated_reordered_frames"

    def start(self, bench) -> None:
        self.wire = DuplicateReorder(np.random.default_rng(12))
        bench.vehicle.ap.wire.fault = self.wire

    def stop(self, bench) -> None:
        bench.vehicle.ap.wire.release()
        bench.vehicle.ap.wire.fault = None

    def facts(self, bench) -> dict:
        return {"frames_duplicated": self.wire.frames}


class SecondVehicle(Fault):
    """Another autopilot (system 43) on the same link: heartbeats and positions 5 km away, at our rate."""

    name = "second_vehicle"

    def start(self, bench) -> None:
        self.other = ScriptedAutopilot(bench.port, bench.world, system=43, signing_key=bench.key)
        self.next_beat = self.next_fix = 0.0
        self.fixes = 0

    def tick(self, bench) -> None:
        now, v = time.monotonic(), bench.vehicle
        self.other.poll()
        if now >= self.next_beat:
            self.other.heartbeat()
            self.next_beat = now + 1.0
        if now >= self.next_fix:
            n, e = _teleported(v)
            self.other.position(0, n, e, float(v._obs[2]), float(v._obs[3]), ms_offset=v.time_ms())
            self.fixes += 1
            self.next_fix = now + 1.0 / v.speedup
        return None

    def stop(self, bench) -> None:
        self.other.close()

    def facts(self, bench) -> dict:
        latched = bench.summary().get("autopilot")
        return {"other_fixes": self.fixes, "latched": latched}


class Flood(Fault):
    name = "flood_10000_per_s"

    def __init__(self, rate: float = 10_000.0, seconds: float = 10.0) -> None:
        self.rate, self.seconds = rate, seconds

    def start(self, bench) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "companion.flood", "--port", str(bench.port), "--rate",
                                      f"{self.rate:g}", "--seconds", f"{self.seconds:g}", "--system",
                                      str(bench.vehicle.ap.system)], stdout=subprocess.PIPE, text=True,
                                     cwd=bench.root)

    def stop(self, bench) -> None:
        out, _ = self.proc.communicate(timeout=30)
        self.report = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}

    def facts(self, bench) -> dict:
        return {"flood": {k: self.report.get(k) for k in ("frames_sent", "frames_not_sent", "rate_achieved")}}


class AbortingUploader(PlanUploader):
    """An upload that stops answering half way (after item `stop_at - 1`): the receiver must time out."""

    def __init__(self, *args, stop_at: int, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.stop_at = stop_at

    def handle(self, msg) -> bool:
        if msg.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and int(msg.seq) >= self.stop_at:
            return False
        return super().handle(msg)

    def poll(self) -> None:
        if self._highest + 1 < self.stop_at:
            super().poll()


class BadUploads(Fault):
    """An upload aborted half way (the uploader falls silent: the companion times out), then one with a
    victim at sea (refused): the companion keeps the victims it had."""

    name = "upload_aborted_and_bad_item"
    seconds = 14.0

    def start(self, bench) -> None:
        self.before = bench.summary().get("victims")
        w, v = bench.world, bench.vehicle
        good = [(x.lat, x.lon, x.elevation) for x in w.victims]
        hospital = (w.hospital.lat, w.hospital.lon, w.hospital.elevation)
        self.aborted = AbortingUploader(v.ap.mav, v.ap.mav.send, v.ap.system, 191, MISSION,
                                        victim_items(good + [hospital]), stop_at=len(good))
        self.bad = PlanUploader(v.ap.mav, v.ap.mav.send, v.ap.system, 191, MISSION,
                                victim_items(good + [(42.70, 9.50, 0.0)]))     # the sea east of Bastia
        self.t0 = time.monotonic()
        self.aborted.start()
        v.uploads += [self.aborted, self.bad]

    def tick(self, bench) -> None:
        if self.bad.state == "idle" and time.monotonic() - self.t0 > 10.5:   # the first one abandoned by now
            self.bad.start()

    def stop(self, bench) -> None:
        bench.vehicle.uploads.clear()

    def facts(self, bench) -> dict:
        s = bench.summary()
        return {"bad_item_result": self.bad.result, "victims_before": self.before, "victims_after": s.get("victims"),
                "uploads_abandoned": _abandoned(s)}


def _abandoned(summary: dict) -> int:
    return sum(1 for e in summary.get("link_events", []) if e.get("event") == "transfer_abandoned")


class WorkerRaises(Fault):
    name = "worker_raises"
    seconds = 3.0

    def worker_fault(self, step: int) -> str:
        return f"policy:raise@{step}"


class WorkerHangs(Fault):
    name = "worker_hangs_past_budget"
    seconds = 4.0
    hang_s = 3.0

    def worker_fault(self, step: int) -> str:
        return f"policy:hang@{step}:{self.hang_s:g}"


class Injection(Fault):
    """With a key set: a mission upload, a PARAM_SET and a command from a sender without the key, then
    from one with a wrong key. None may be applied; each is refused and counted."""

    name = "unsigned_and_badly_signed_injection"
    seconds = 6.0

    def start(self, bench) -> None:
        s = bench.summary()
        self.before = (s.get("victims"), s["config"]["particles"], _refused(s))
        self.senders = [ScriptedAutopilot(bench.port, bench.world, system=255, component=190, signing_key=key)
                        for key in (None, bytes(32))]
        self.t0 = time.monotonic()
        self.sent = [False, False]

    def tick(self, bench) -> None:
        for i, ap in enumerate(self.senders):
            ap.poll()
            if not self.sent[i] and time.monotonic() - self.t0 > 2.5 * i:
                self._inject(bench, ap)
                self.sent[i] = True

    def _inject(self, bench, ap) -> None:
        system, w = bench.vehicle.ap.system, bench.world
        items = victim_items([(w.hospital.lat, w.hospital.lon, w.hospital.elevation)])
        PlanUploader(ap.mav, ap.mav.send, system, 191, MISSION, items).start()
        ap.mav.param_set_send(system, 191, b"SM2P_PARTICLES", 400.0, 6)
        ap.mav.command_long_send(system, 191, MAV_CMD_REQUEST_MESSAGE, 0, MSG_SM2P_ADVICE, 0, 0, 0, 0, 0, 0)

    def stop(self, bench) -> None:
        for ap in self.senders:
            ap.close()

    def facts(self, bench) -> dict:
        s = bench.summary()
        return {"refused": _refused(s) - self.before[2], "victims_kept": s.get("victims") == self.before[0],
                "particles_kept": s["config"]["particles"] == self.before[1]}


def _refused(summary: dict) -> int:
    return int(summary.get("link", {}).get("router", {}).get("rx_signature_refused", 0))


class Reboot(Fault):
    """The autopilot reboots: 3 s of silence, then its clock from zero and its stream rates forgotten."""

    name = "autopilot_reboot"
    seconds = 3.0

    def start(self, bench) -> None:
        bench.vehicle.silent = True

    def stop(self, bench) -> None:
        bench.vehicle.reboot()
        bench.vehicle.silent = False

    def facts(self, bench) -> dict:
        return {"reboots_seen": bench.summary().get("reboots")}


def matrix() -> list[Fault]:
    """The faults in the order they are played (the reboot last: it restarts the autopilot's clock)."""
    return [Silence(), Garbage(), BadFixes(), DuplicateReordered(), SecondVehicle(), Flood(), BadUploads(),
            WorkerRaises(), WorkerHangs(), Injection(), Reboot()]
