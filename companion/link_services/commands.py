"""The commands addressed to the companion (component 191): each gets its COMMAND_ACK from the
command server (companion/mavlink/command_server.py); MAV_CMD_REQUEST_MESSAGE sends the last advice
or a heartbeat after it, anything else is unsupported."""
from __future__ import annotations

from typing import Any, Callable

from companion.mavlink.command_server import CommandReply, CommandServer
from companion.mavlink.enums import MAV_CMD_REQUEST_MESSAGE, MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MSG_ID_HEARTBEAT


class CompanionCommands:
    """Counts "commands" in `stats`; `heartbeat()` sends a heartbeat now; `advice_id` is the dialect's
    SM2P_ADVICE message id."""

    def __init__(self, mav: Any, send: Callable[[Any], Any], advice_id: int, heartbeat: Callable[[], None],
                 stats: dict) -> None:
        self.send = send
        self.advice_id = advice_id
        self.heartbeat = heartbeat
        self.stats = stats
        self.last_advice = None           # the last SM2P_ADVICE posted (set from any thread)
        self.server = CommandServer(mav, send, {MAV_CMD_REQUEST_MESSAGE: self.request_message})

    def handle(self, msg) -> None:
        """A COMMAND_LONG or COMMAND_INT addressed to the companion: its COMMAND_ACK, then what it asked."""
        self.stats["commands"] += 1
        self.server.handle(msg)

    def request_message(self, msg) -> CommandReply:
        wanted, advice = int(msg.param1), self.last_advice
        if wanted == self.advice_id and advice is not None:
            return CommandReply(MAV_RESULT_ACCEPTED, lambda: self.send(advice))
        if wanted == MSG_ID_HEARTBEAT:
            return CommandReply(MAV_RESULT_ACCEPTED, self.heartbeat)
        return CommandReply(MAV_RESULT_DENIED)
