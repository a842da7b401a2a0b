"""Commands that compose the two sides (in-process simulation), and benchmarks.

This is the only package allowed to import both :mod:`autopilot` and :mod:`sitl`.
"""
