"""The one source of the defaults every layer shares (mm, rad, s).

The command line, the Slicer module, the study and the library's dataclasses all take their
defaults from here, so a default changes in one place.
"""

from __future__ import annotations

#: Safety margin from the hematoma wall (mm): the paper's 5 mm.
MARGIN_MM = 5.0
#: Margin method: Euclidean distance-transform erosion ("distance") or the paper's Eq. (1) ("centroid").
MARGIN_METHOD = "distance"
#: Isotropic planning voxel edge (mm).
VOXEL_SIZE_MM = 1.0
#: Cost weights (beta1, beta2, alpha) of Eq. (10), the paper's.
WEIGHTS = (0.7, 0.15, 0.15)
#: Spherical shells of the VCPP wavefront (the paper's N).
SHELLS = 10
#: Tip jump (mm) above which a move goes through sheathed intermediate configurations.
JUMP_MM = 15.0
#: Seed of the tie-breaking priorities.
SEED = 0
#: Radius (mm) the suction clears around the tip path.
ASPIRATION_RADIUS_MM = 2.0
#: Time (s) the robot stays at each visited waypoint for suction, in every execution estimate.
DWELL_S = 1.0
#: MISTIE III's surgical-performance threshold: at least this share of the clot removed.
REDUCTION_TARGET = 0.70
#: Clearance (mm) every part of the robot keeps from structures to avoid.
CLEARANCE_MM = 1.0
#: The default tube of the simulation set.
TUBE = "r17"
#: The planner used when none is named.
PLANNER = "vcpp"
#: OpenIGTLink's registered port.
PORT = 18944
#: Host of the actuator controller.
HOST = "127.0.0.1"
#: Waypoints in flight at once during streaming execution.
WINDOW = 8
#: Connect timeout (s).
CONNECT_TIMEOUT_S = 5.0
#: The clinical residual target (ml): MISTIE III's end-of-treatment threshold.
RESIDUAL_TARGET_ML = 15.0
