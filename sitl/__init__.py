"""The vessel side: the paper's 3-DOF boat, its environment, and (later) the
process that speaks MAVLink as a vehicle. Never imports :mod:`autopilot`."""
