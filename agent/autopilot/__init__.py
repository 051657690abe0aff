"""The agent's MAVLink edge (issue 9 items 4-5): the link owner (:mod:`.link`), the autopilot
differences picked from the HEARTBEAT (:mod:`.flavours`) and one setpoint sink per output
(:mod:`.sinks`). Only the runtime's loop thread calls into these: pymavlink is not
thread-safe, so the link has exactly one owner that reads and writes it."""
