"""The workshop: benchmarks that print the figures docs/performance.md states (``python -m tools.bench.NAME``;
they assert nothing, and no test times anything), and the harnesses they share with the tests: a lossy UDP
relay (relay.py), a scripted ground station and service (station.py), a mission-file fuzzer (mission_fuzz.py).
The product's commands are the modules of tools/ itself."""
