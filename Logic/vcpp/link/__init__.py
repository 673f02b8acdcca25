"""The robot link: the OpenIGTLink codec (:mod:`.igtl`), the robot protocol's names and a
message socket (:mod:`.protocol`), plan execution (:mod:`.execution`) and the simulated
actuator controller (:mod:`.controller`). Needs numpy and the plan document only."""
