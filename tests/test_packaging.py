"""What a non-editable install (`pip install .`) carries, and missions named by their example name."""

from __future__ import annotations

import fnmatch
import tomllib
from pathlib import Path

import pytest

from mission.load import EXAMPLES, MissionError, load

ROOT = Path(__file__).resolve().parent.parent


def test_every_example_file_is_package_data() -> None:
    """harbour.toml and blueboat.toml need harbour.plan beside them in site-packages too."""
    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["mission"]
    files = [f.relative_to(ROOT / "mission").as_posix() for f in EXAMPLES.iterdir() if f.is_file()]
    assert files
    missing = [f for f in files if not any(fnmatch.fnmatch(f, g) for g in globs)]
    assert not missing, f"not installed by pip install .: {missing}"


def test_a_shipped_example_loads_by_name_from_any_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert load("harbour").name == "harbour"  # its harbour.plan is found beside the shipped toml
    assert load("paper.toml").name == "paper"
    with pytest.raises(MissionError, match=r"no such mission file \(shipped examples, usable by name: .*paper"):
        load("nonesuch")


def test_a_waypoint_file_given_as_a_mission_suggests_convert() -> None:
    with pytest.raises(MissionError, match=r"harbour.plan: a waypoint file, not a mission: make one with "
                                           r"'asv-mission convert .*harbour.plan -o MISSION.toml'"):
        load(EXAMPLES / "harbour.plan")


def _project_texts() -> list[Path]:
    return [p for pkg in ("autopilot", "sitl", "mission", "tools", "docs", "tests") for p in (ROOT / pkg).rglob("*")
            if p.suffix in (".py", ".md", ".toml") and p.name != "test_packaging.py"] + [ROOT / "README.md"]


def test_docs_cite_only_what_the_project_has() -> None:
    """The design notes live in docs/design.md; nothing cites a file outside the repository."""
    import re

    sections = set(re.findall(r"^## (\d+)\.", (ROOT / "docs" / "design.md").read_text(), re.M))
    for path in _project_texts():
        text = path.read_text(errors="replace")
        assert "DESIGN.md" not in text and "../shared" not in text, path
        for n in re.findall(r"docs/design\.md §(\d+)", text):
            assert n in sections, f"{path.relative_to(ROOT)} cites docs/design.md §{n}, which does not exist"
