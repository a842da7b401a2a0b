"""The files that run the service on a companion computer (mission/service/): the systemd unit and the BlueOS
extension's Dockerfile. Neither is run here (no systemd PID 1, no Docker engine): their contents are checked, and
the command lines they start are parsed by asv-autopilot's own parser."""

from __future__ import annotations

import configparser
import json
import re
import shlex
import tomllib

from conftest import ROOT

from autopilot.cli import build_parser

SERVICE = ROOT / "mission" / "service"
BLUEOS_TYPES = ("device-integration", "tool", "example", "theme", "other")


def _labels(text: str) -> dict[str, str]:
    """The Dockerfile's LABEL key=value pairs, continuation lines joined, quotes removed."""
    joined = re.sub(r"\\\n", "", text)
    out = {}
    for line in joined.splitlines():
        m = re.match(r"LABEL (\w+)=(.*)$", line.strip())
        if m:
            value = m.group(2).strip()
            out[m.group(1)] = value[1:-1] if value[:1] in "'\"" and value[-1:] == value[:1] else value
    return out


def test_the_systemd_unit_starts_the_service_as_the_parser_takes_it_and_stops_it_with_sigterm() -> None:
    unit = configparser.ConfigParser(interpolation=None, strict=True)
    unit.read_string((SERVICE / "asv-autopilot.service").read_text().replace("\\\n", " "))
    svc = unit["Service"]
    assert svc["KillSignal"] == "SIGTERM" and svc["Restart"] == "on-failure"
    assert unit["Install"]["WantedBy"] == "multi-user.target"
    assert "mavlink-router.service" in unit["Unit"]["After"]
    argv = shlex.split(svc["ExecStart"])
    assert argv[0].endswith("asv-autopilot")
    args = build_parser().parse_args(argv[1:])
    assert args.standby and args.vehicle == "ardupilot-rover" and args.link == "udpin:127.0.0.1:14540"
    assert str(args.runs) == "/var/lib/asv/runs" and args.rerun.mode == "off"


def test_the_blueos_dockerfile_carries_the_labels_blueos_reads_and_a_command_the_parser_takes() -> None:
    text = (SERVICE / "Dockerfile").read_text()
    labels = _labels(text)
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert labels["version"] == version
    assert labels["type"] in BLUEOS_TYPES
    tags = json.loads(labels["tags"])
    assert isinstance(tags, list) and "autopilot" in tags
    authors = json.loads(labels["authors"])
    assert authors and all({"name", "email"} <= set(a) for a in authors)
    assert labels["readme"].startswith("https://") and labels["readme"].endswith(".md")
    perms = json.loads(labels["permissions"])
    assert perms["HostConfig"]["NetworkMode"] == "host"
    assert any(b.endswith(":/data") for b in perms["HostConfig"]["Binds"])
    assert json.loads(labels["links"]) and json.loads(labels["company"])["name"]
    cmd = json.loads(re.search(r"^CMD (\[.*\])$", re.sub(r"\\\n", "", text), re.M).group(1))  # type: ignore[union-attr]
    line = cmd[-1].split("exec ", 1)[1]
    argv = shlex.split(line)
    args = build_parser().parse_args(argv[1:])
    assert argv[0] == "asv-autopilot" and args.standby and str(args.runs) == "/data/runs"
    for copied in re.findall(r"^COPY (\S+)", text, re.M):
        assert (ROOT / copied).exists(), copied  # every file the image copies is in the repository


def test_the_unit_and_the_dockerfile_ship_with_the_package() -> None:
    """pip install puts them beside the examples, for a companion computer without a clone."""
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["mission"]
    assert "service/*" in data
