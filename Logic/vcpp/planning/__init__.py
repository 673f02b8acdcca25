"""Planning: the workspace (reachable voxels), the planners behind one interface and their
registry, the greedy tour, via insertion, metrics and the whole timed pipeline.

Importing this package loads nothing: :mod:`.registry` names the planners lazily, so the plan
document can check a planner name without importing numba or scipy."""
