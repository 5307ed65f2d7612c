"""Independent reference solvers for the tests' cross-checks (not used by the planner)."""
