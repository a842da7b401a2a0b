"""What a run's records say: tracking metrics (metrics.py) and the limit-cycle detector (oscillation.py)."""
