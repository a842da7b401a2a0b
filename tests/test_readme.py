"""README.md: its command reference is the parsers' own, its contents list and links lead somewhere, and
.ci/run runs the test command it gives."""

from __future__ import annotations

import re
from pathlib import Path

from tools.synopsis import BEGIN, END, block

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()


def test_the_command_reference_is_what_the_parsers_say() -> None:
    start, end = README.index(BEGIN), README.index(END) + len(END)
    assert README[start:end] == block(), "README.md's synopses drifted from --help: python -m tools.synopsis --write"


def _anchor(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def test_the_contents_list_and_local_links_lead_somewhere() -> None:
    anchors = {_anchor(h) for h in re.findall(r"^#{2,4} (.+)$", README, re.M)}
    for target in re.findall(r"\]\(#([^)]+)\)", README):
        assert target in anchors, f"contents entry #{target} has no heading"
    for link in re.findall(r"\]\(((?:docs|mission)/[^)#]+)\)", README):
        assert (ROOT / link).exists(), f"README links to {link}, which does not exist"


def test_ci_runs_the_readmes_test_command() -> None:
    commands = re.findall(r"```sh\n(.+?)\n```", README)
    test_cmd = next(c for c in commands if "pytest" in c)
    ci = (ROOT / ".ci" / "run").read_text()
    assert test_cmd in ci, f".ci/run does not run the README's test command: {test_cmd}"
