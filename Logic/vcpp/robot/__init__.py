"""The concentric-tube robot: tube parameters and kinematics (:mod:`.kinematics`), the entry
frame robot -> RAS (:mod:`.entry`) and the compiled tube-inside checks (:mod:`.checks`).
``kinematics`` and ``entry`` need numpy only, so executing a plan can use them without numba."""
