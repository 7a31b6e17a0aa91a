"""The server side of MAVLink's command protocol for one component, as MAVSDK splits its services.

A COMMAND_LONG or COMMAND_INT handed to `handle` gets exactly one COMMAND_ACK: the result its handler
returns, MAV_RESULT_UNSUPPORTED for a command without one. What the command asked for (a message for
MAV_CMD_REQUEST_MESSAGE, an interval for MAV_CMD_GET_MESSAGE_INTERVAL) is sent after the ACK, as the
protocol orders them. The SITL's autopilot and the companion each register their own handlers; which
commands reach `handle` (the addressing) stays with the caller.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from companion.mavlink.enums import MAV_RESULT_UNSUPPORTED


@dataclass(frozen=True)
class CommandReply:
    result: int                                   # MAV_RESULT
    then: Callable[[], None] | None = None        # sends what the command asked for, after the ACK


Handler = Callable[[Any], CommandReply]


class CommandServer:
    def __init__(self, encoder: Any, send: Callable[[Any], None], handlers: dict[int, Handler]) -> None:
        self.encoder = encoder      # a MAVLink object of the dialect (command_ack_encode)
        self.send = send
        self.handlers = dict(handlers)

    def handle(self, msg) -> int:
        """Answer one command message; its MAV_RESULT."""
        command = int(msg.command)
        handler = self.handlers.get(command)
        reply = handler(msg) if handler is not None else CommandReply(MAV_RESULT_UNSUPPORTED)
        self.send(self.encoder.command_ack_encode(command, reply.result, 0, 0, msg.get_srcSystem(),
                                                  msg.get_srcComponent()))
        if reply.then is not None:
            reply.then()
        return reply.result
