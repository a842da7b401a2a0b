"""The vehicle's parameter list: the mission's hull, speed and gains (read-only: the mission file sets them) and
a personality's own (settable where the personality says), over PARAM_REQUEST_LIST, _READ and _SET."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from mission.schema import Mission
from sitl.mavlink_io import ParamRequestIn, VehicleLink


def mission_params(mission: Mission) -> dict[str, float]:
    """The mission's hull, speed and gains as MAVLink parameters (names of at most 16 characters), e.g.
    ASV_M11, ASV_U_D, FT_K2, OBS_MU1, LOS_DELTA."""
    c = mission.controller
    out: dict[str, float] = {"ASV_U_D": mission.u_d}
    for prefix, obj in (("ASV", mission.vessel), ("LOS", c.guidance), ("OBS", c.observer), ("FT", c.ft),
                        ("DSC", c.dsc), ("PID", c.pid)):
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                out[f"{prefix}_{f.name.upper()}"[:16]] = float(value)
    return out


def answer_param(link: VehicleLink, rec: ParamRequestIn, names: list[str], table: dict[str, float],
                 settable: Callable[[str], bool], set_param: Callable[[str, float], None],
                 event: Callable[[str, str], None]) -> None:
    """PARAM_REQUEST_LIST: every parameter; _READ: one by name or index; _SET: set if settable, then echo."""
    if rec.name is None and rec.index < 0:
        for i, name in enumerate(names):
            link.send_param(name, table[name], len(names), i)
        return
    if rec.name is None:
        if rec.index < len(names):
            link.send_param(names[rec.index], table[names[rec.index]], len(names), rec.index)
        return
    if rec.name not in table:
        if rec.value is not None:
            event(f"PARAM_SET {rec.name[:16]}: no such parameter", "WARNING")
        return
    if rec.value is not None:
        if settable(rec.name):
            set_param(rec.name, rec.value)
            event(f"{rec.name} is {table[rec.name]:g}", "NOTICE")
        else:
            event(f"{rec.name} is read-only: the mission file sets it", "WARNING")
    link.send_param(rec.name, table[rec.name], len(names), names.index(rec.name))
