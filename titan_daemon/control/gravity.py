"""Gravity, one value for the controller and the paper's computations (the simulated
plant takes MuJoCo's own)."""

G = 9.8
"""Gravitational acceleration [m/s^2]: the paper's value."""
