"""Controllable congestion: METANET, smoothed nonlinear MPC on IPOPT, the metric."""
__version__ = "0.1.0"
