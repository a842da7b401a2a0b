"""The autopilot's modes, a class each in a file of its own, as ArduPilot Rover has them (Rover/mode.h;
mode_hold.cpp, mode_auto.cpp, ...): ``enter()`` when the machine switches to the mode, ``update()`` once a tick,
``exit()`` when it switches away. :meth:`autopilot.loop.Autopilot.set_mode` is the one place that calls them.

- standby: commands nothing, does not arm; waits for a start (a service), or for the vehicle (one-shot);
- preparing: the run's path (the vehicle's plan, read when the run starts), the vehicle's streams, its
  pre-arm checks, its mode and arming, one step a tick;
- following: the laws, once a tick, on the newest believed state;
- paused: zero thrust (the boat drifts, as Rover's HOLD leaves a boat; on ArduPilot the boat is put in HOLD);
- holding: station kept at a point against the water (autopilot/station.py): a pause, the path's end, a loiter;
- returning: home along a straight line with the paper's laws, then holding there;
- handed back: zero, the RC channels released, HOLD, disarm; then standby, or the process's exit.
"""

from autopilot.modes.base import Mode
from autopilot.modes.following import Following
from autopilot.modes.handed_back import HandedBack
from autopilot.modes.holding import Holding
from autopilot.modes.paused import Paused
from autopilot.modes.preparing import Preparing
from autopilot.modes.returning import Returning
from autopilot.modes.standby import Standby

MODES: tuple[type[Mode], ...] = (Standby, Preparing, Following, Paused, Holding, Returning, HandedBack)
__all__ = ["MODES", "Following", "HandedBack", "Holding", "Mode", "Paused", "Preparing", "Returning", "Standby"]
