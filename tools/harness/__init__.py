"""The workshop's harness: what the benchmarks (tools/bench) and the tests share to drive the real processes and
the worlds they run in, so that the figures the docs state and the tests' assertions come from the same code.

- relay.py: a lossy, delaying, capturing UDP relay between two processes, and stopping exactly the processes
  started (by pid);
- station.py: a scripted ground station and the operator's service (the SITL pair in --standby);
- mission_fuzz.py: hostile mutations of mission files, and what loading and running make of them;
- worlds.py: the realistic world of a hull, as --set keys;
- holds.py: the station-keeping law holding a point in process, on the vessel model.

Not the product (no command imports it), and not in tests/: the benchmarks need it too, and they run from
``python -m tools.bench.NAME``.
"""
