"""Messages in: each record the link gives (autopilot/mavlink_io.py) goes to the part that owns it, as ArduPilot's
GCS_MAVLink_Rover.cpp hands each message to its handler.

- states (ODOMETRY, or ArduPilot's pieces assembled) to the gate (autopilot/state_gate.py); a state the vehicle
  sent again in lockstep (our answer to it was lost) is answered again at once, rather than stall until the
  stale-state failsafe;
- the vehicle's heartbeat, pre-arm report, navigation filter and texts to the gate, and its heartbeat on to
  the operator (autopilot/operator.py: a mode change is the operator's word);
- TIMESYNC answers to the clock (autopilot/state_age.py);
- COMMAND_ACKs to the handshakes that wait for them (autopilot/handshake.py), numbered;
- the mission protocol's answers to the transfer in progress (mission/mavlink/protocol.py);
- the ground station's heartbeat to the supervisor (the GCS failsafe), its commands to the operator.

Each datagram's arrival is the kernel's stamp: a loop the machine stalled reads late, and a state taken as
arrived when read is older than its age says.
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING

from autopilot.mavlink_io import (
    AckIn,
    AttitudeIn,
    CommandIn,
    GcsHeartbeatIn,
    GlobalPositionIn,
    HeartbeatIn,
    LocalPositionIn,
    MissionCurrentIn,
    MissionIn,
    NavIn,
    OriginIn,
    ReadyIn,
    SetCurrentIn,
    StateIn,
    TextIn,
    TimesyncIn,
)
from mission.mavlink.protocol import Download, Upload

if TYPE_CHECKING:
    from autopilot.loop import Autopilot

ACKS_KEPT = 64  # COMMAND_ACKs remembered for the handshakes that wait for one
ASSEMBLED = (LocalPositionIn, GlobalPositionIn, AttitudeIn, OriginIn)  # ArduPilot's pieces of a state


class Inbound:
    def __init__(self, ap: Autopilot) -> None:
        self.ap = ap
        self.acks: deque[tuple[int, AckIn]] = deque(maxlen=ACKS_KEPT)
        self.acks_seen = 0
        self.transfer: Download | Upload | None = None  # the mission protocol's transfer in progress
        self.foreign_said: set[tuple[int, int]] = set()
        self.resent = 0  # states answered again (over all runs)

    def acks_since(self, mark: int) -> list[AckIn]:
        return [ack for n, ack in self.acks if n > mark]

    def begin(self, transfer: Download | Upload) -> Download | Upload:
        """A mission transfer (a download or an upload) the answers go to, from now on."""
        self.transfer = transfer
        return transfer

    def pump(self, timeout: float) -> None:
        """Wait up to timeout [s] for input and take in all there is."""
        ap = self.ap
        gate = ap.gate
        ap.link.wait(timeout)
        now = ap.clock()
        for raw, waited in ap.link.poll_timed():
            run = ap.run
            if run is not None and waited > run.max_state_wait_s:
                run.max_state_wait_s = waited
            arrived = now - waited
            rec: object = raw
            if gate.assembler is not None and isinstance(raw, ASSEMBLED):
                rec = gate.assembler.feed(raw)
                if rec is None:
                    continue
            if isinstance(rec, StateIn):
                if not gate.offer(rec, arrived):
                    self._again(rec)
            elif isinstance(rec, HeartbeatIn):
                ap.operator.vehicle_heartbeat(rec, gate.heartbeat(rec, now))
            elif isinstance(rec, AckIn):
                self.acks_seen += 1
                self.acks.append((self.acks_seen, rec))
            elif isinstance(rec, ReadyIn):
                gate.ready = rec
            elif isinstance(rec, NavIn):
                gate.navigation(rec)
            elif isinstance(rec, TimesyncIn):
                ap.state_age.reply(rec, arrived, gate.latest, gate.latest_wall)
            elif isinstance(rec, TextIn):
                gate.text(rec)
            elif isinstance(rec, GcsHeartbeatIn):
                ap.supervisor.gcs_heard(rec, now)
            elif isinstance(rec, CommandIn):
                ap.operator.command(rec)
            elif isinstance(rec, SetCurrentIn):
                ap.operator.set_current(rec)
            elif isinstance(rec, MissionIn):
                self._mission(rec, now)
            elif isinstance(rec, MissionCurrentIn):
                ap.operator.mission_current(rec)
        self._foreign()

    def _again(self, rec: StateIn) -> None:
        """A state no newer than the believed one: in lockstep, the vehicle sent the same state again because our
        answer to it was lost; it is answered again at once."""
        ap, run, latest = self.ap, self.ap.run, self.ap.gate.latest
        if (ap.cfg.lockstep and run is not None and latest is not None
                and rec.time_usec == latest.time_usec == run.last_used_usec and rec == latest
                and run.last_out is not None):
            run.resent += 1
            self.resent += 1
            run.output.send(ap.link, *run.last_out)

    def _foreign(self) -> None:
        ap = self.ap
        foreign = getattr(ap.link, "foreign", None)
        if foreign and len(foreign) > len(self.foreign_said):
            for who in foreign:
                if who not in self.foreign_said:
                    self.foreign_said.add(who)
                    vid = getattr(ap.link, "vehicle", None) or ("?", "?")
                    ap.say(f"ignoring {who[0]}:{who[1]}: state and acks are believed from the vehicle "
                           f"({vid[0]}:{vid[1]}) only", "WARN")

    def _mission(self, rec: MissionIn, now: float) -> None:
        t = self.transfer
        peer = self.ap.link.vehicle or (1, 1)
        if t is None:
            return
        if isinstance(t, Download):
            if rec.kind == "count":
                t.on_count(peer, rec.n, rec.mission_type, now)
            elif rec.kind == "item" and rec.item is not None:
                t.on_item(peer, rec.item, now)
            elif rec.kind == "ack":
                t.on_ack(peer, rec.n, rec.mission_type, now)
        elif rec.kind == "request":
            t.on_request(peer, rec.n, rec.mission_type, now)
        elif rec.kind == "ack":
            t.on_ack(peer, rec.n, rec.mission_type, now)
