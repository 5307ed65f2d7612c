"""riemannian_planner: optimal trajectories from the Pontryagin optimal spline equation."""
__version__ = '0.1.0'
