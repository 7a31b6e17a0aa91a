"""What the co-pilot says on the link: each step's SM2P_ADVICE, the values stock ground stations can
plot (NAMED_VALUE_FLOAT), the mission and the advice in words (STATUSTEXT, said when they change or
every SM2P_ADV_RATE steps), and the pace of its warnings."""
from __future__ import annotations

import math

import numpy as np

from companion.advice import Advice, advice_text, encode_advice
from companion.mavlink.enums import MAV_SEVERITY_INFO, MAV_SEVERITY_NOTICE

# A bad stream repeats itself at 1 Hz: the same warning is said at most this often.
WARN_EVERY_S = 10.0
MISSION_WORDS = {"move": "to", "deliver": "deliver to", "pickup": "pick-up", "give_up": "give up"}


class AdvicePublisher:
    """Sends advices on `link` (companion.link.CompanionLink) in the world's `frame`."""

    def __init__(self, link, frame) -> None:
        self.link = link
        self.frame = frame
        self.advice_every = 1               # SM2P_ADV_RATE: the advice in words every N steps
        self._mission_said = None
        self._advice_said = None

    def publish(self, advice: Advice) -> None:
        mav = self.link.router.mav
        self.link.post(encode_advice(mav, self.frame, advice))
        self._post_plot_values(mav, advice)
        self._say_mission(advice)
        self._say_advice(advice)

    def _post_plot_values(self, mav, advice: Advice) -> None:
        """What stock ground stations can plot: the advice's Q, the belief's spread and ESS, planning time."""
        spread = float(np.hypot(advice.std[0], advice.std[1])) if advice.std is not None else math.nan
        for name, value in (("SM2P_Q", advice.expected_value), ("SM2P_SPRD", spread), ("SM2P_ESS", advice.ess),
                            ("SM2P_PLMS", advice.planning_ms)):
            self.link.post(mav.named_value_float_encode(advice.time_boot_ms & 0xFFFFFFFF, name.encode("ascii"),
                                                        float(value)))

    def _say_mission(self, advice: Advice) -> None:
        """A new mission target, once."""
        mission = (advice.mission_kind, advice.target_label)
        if mission == self._mission_said or advice.mission_kind == "none":
            return
        words = MISSION_WORDS.get(advice.mission_kind, advice.mission_kind)
        self.link.statustext(MAV_SEVERITY_NOTICE, f"SM2P: mission k{advice.step}: {words} "
                                                  f"{advice.target_label}".rstrip())
        self._mission_said = mission

    def _say_advice(self, advice: Advice) -> None:
        """The advice in words: when it changes, and every `advice_every` steps."""
        said = (advice.action, advice.mission_kind, advice.target_label)
        if advice.step % self.advice_every != 0 and said == self._advice_said:
            return
        mean = advice.mean
        self.link.statustext(MAV_SEVERITY_INFO, advice_text(advice, None if mean is None else (mean[0], mean[1])))
        self._advice_said = said


class WarningPace:
    """The same warning text at most every WARN_EVERY_S on `clock` (the co-pilot's: the log's in a
    replay, so a replay warns as the recorded run did)."""

    def __init__(self, clock) -> None:
        self.clock = clock
        self._said: dict[str, float] = {}      # text -> when it was last said

    def due(self, text: str) -> bool:
        """Whether to say `text` now (if so, it counts as said now)."""
        now = self.clock()
        if now - self._said.get(text, -math.inf) < WARN_EVERY_S:
            return False
        self._said[text] = now
        return True
