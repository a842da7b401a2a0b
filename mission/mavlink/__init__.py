"""The MAVLink face both processes share: the wire contract (wire.py), the endpoint that opens connections
(endpoint.py), message signing (signing.py), the logs a link writes and reads (logs.py), the mission protocol
as plain state machines (protocol.py), and ArduPilot's own conventions (ardupilot.py: its modes, its RC
channels)."""
