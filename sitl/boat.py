"""The simulated boat a vehicle process runs: the vessel (1)-(2) stepped by dt with the command held, what its
[sensors] report, and the truth of each step recorded. The MAVLink face around it is :class:`sitl.runner.Vehicle`,
which sends each state (``_send_state``) and takes the commands."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from mission.mavlink.wire import denormalize, to_usec
from mission.runs.record import CsvRecord
from mission.runs.sink import ViewSink
from mission.schema import Mission
from sitl.environment import Environment
from sitl.sensors import Measurement, SensorModel
from sitl.vessel import VesselSim, VesselState

if TYPE_CHECKING:
    from sitl.runner import VehicleConfig


class Boat:
    """The vessel, its sensors and the command in force."""

    def __init__(self, mission: Mission, cfg: VehicleConfig, truth: CsvRecord | None, view: ViewSink | None,
                 clock: Callable[[], float]) -> None:
        self.mission = mission
        self.cfg = cfg
        self.truth = truth
        self.view = view  # see mission/runs/view.py
        self.clock = clock
        s0 = mission.start
        self.sim = VesselSim(
            mission.plant, Environment(mission.disturbance, mission.plant),
            VesselState(s0.x, s0.y, s0.psi, s0.u, s0.v, s0.r), mission.run.max_substep_s,
        )
        self.dt = 1.0 / cfg.rate_hz
        self.sensors = SensorModel(mission.sensors)  # [sensors]: what ODOMETRY reports (sitl/sensors.py)
        self.measured: Measurement | None = None  # the last measurement sent to the autopilot
        self.step_wall: float | None = None  # wall time of the last step (TIMESYNC answers)
        self.awaiting: int | None = None  # lockstep: the stamp of the state whose answer steps the boat
        self.k = 0
        self.armed = False
        self.was_armed = False
        self.cmd = (0.0, 0.0)  # normalized surge, yaw of the last command
        self.cmd_armed = False
        self.cmd_usec = 0  # the state stamp the last command answered (its time_usec)
        self.commanded_since_arm = False  # lockstep: the autopilot has steered since the boat was armed
        self.last_cmd_wall = -math.inf
        self.timed_out = False

    def _send_state(self) -> None:
        """Send the state just stepped to (the vehicle's face)."""
        raise NotImplementedError

    # ------------------------------------------------------------ the boat

    @property
    def time_usec(self) -> int:
        return to_usec(self.k * self.dt)

    def _clock_ns(self, now: float) -> int:
        """The vehicle's time now [ns], for TIMESYNC: the last step's time, plus (in real time) the vehicle time
        since it was taken, up to one step."""
        t = self.k * self.dt
        if not self.cfg.lockstep and self.step_wall is not None:
            t += min(self.dt, max(0.0, (now - self.step_wall) * self.cfg.speedup))
        return round(t * 1e9)

    def _applied(self, now: float) -> tuple[float, float, bool]:
        """(tau_u, tau_r, commanded): zero when disarmed or when the command is stale."""
        fresh = now - self.last_cmd_wall <= self.cfg.command_timeout_s
        if self.armed and self.cmd_armed and fresh:
            v = self.mission.vessel
            return denormalize(self.cmd[0], v.tau_u_max), denormalize(self.cmd[1], v.tau_r_max), True
        return 0.0, 0.0, False

    def _step(self, now: float) -> None:
        """Advance one step, send the new state, then record the truth of the step (off the critical path)."""
        tau_u, tau_r, commanded = self._applied(now)
        s = self.sim.state
        usec, t = self.time_usec, self.k * self.dt
        self.sim.advance(tau_u, tau_r, self.dt)
        self.k += 1
        self.step_wall = now
        if not self.sim.state.is_finite():
            raise FloatingPointError(f"vessel state is not finite at t={self.k * self.dt:.3f} s")
        self._send_state()
        self.sim.prepare(self.dt)  # while the autopilot computes, not after its answer arrives
        d = self.sim.d_start  # the true disturbance at the start of the step, as integrated
        if self.view is not None:
            m = self.measured
            self.view.vessel_tick(t, d[0], d[1], d[2], None if self.sensors.ideal or m is None else
                                  (s.x, s.y, t + self.dt - m.t, self.sensors.dropped))
        if self.truth is not None:
            self.truth.write((
                usec, t, now, s.x, s.y, s.psi, s.u, s.v, s.r,
                tau_u, tau_r, d[0], d[1], d[2], self.armed, commanded, self.cmd_usec if commanded else 0,
            ))

    def _measure(self) -> Measurement | None:
        """Offer the true state now to [sensors]; the measurement released now (kept as ``measured``), if any."""
        self.sensors.sample(self.k * self.dt, self.sim.state.as_tuple())
        m = self.sensors.released(self.k * self.dt)
        if m is not None:
            self.measured = m
        return m

