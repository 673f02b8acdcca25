"""The simulated actuator controller and its fault injection: a robot for demos and tests, never
imported by the client side (``vcpp execute``, :mod:`vcpp.link`)."""
