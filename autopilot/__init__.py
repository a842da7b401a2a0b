"""The steering side: the paper's guidance, observer and control laws, sampled
at a fixed rate. Never imports :mod:`sitl`."""
