"""The services the companion's MAVLink link (companion/link.py) is made of, one protocol each, as
MAVSDK splits its plugins: each is a small class with its own state, fed by the link thread (which
owns the ports and routes every message) and sending through the callable it is given.

- outbox.py: what the decision loop posts, queued and sent by the link thread (WakePort, Outbox)
- latch.py: the vehicle's system id, from the first autopilot HEARTBEAT (SystemLatch)
- heartbeat.py: the decision loop's pulse and the companion's HEARTBEAT and boot texts (Health,
  HeartbeatService)
- status_texts.py: STATUSTEXT severities, the SM2P_VERBOSE filter and chunking (StatusTexts)
- telemetry_rates.py: MAV_CMD_SET_MESSAGE_INTERVAL to the autopilot, asked again when silent
  (TelemetryRates)
- commands.py: the commands addressed to the companion (CompanionCommands)
- system_status.py: ONBOARD_COMPUTER_STATUS, CPU load and memory (SystemStatus)
- refusals.py: the STATUSTEXT warning about refused unsigned traffic (RefusalWarnings)
- mission.py: the mission inbox once the map is in, and the cloud ceilings before it (MissionDesk)
"""
