"""The workshop: benchmarks that print the figures docs/performance.md states (``python -m tools.bench.NAME``;
they assert nothing, and no test times anything), and the harnesses they share with the tests: a lossy UDP
relay (relay.py), a scripted ground station and service (station.py), a mission-file fuzzer (mission_fuzz.py).
The product's commands are the modules of tools/ itself."""

import sys
from collections.abc import Iterable


def case_list(text: str, known: Iterable[str], prog: str) -> list[str] | None:
    """--cases a,b,c as a list, or None after saying which are unknown (a benchmark's usage error)."""
    names = list(known)
    cases = [c for c in text.split(",") if c]
    unknown = [c for c in cases if c not in names]
    if unknown:
        print(f"{prog}: unknown case(s) {unknown}; known: {', '.join(names)}", file=sys.stderr)
        return None
    return cases
