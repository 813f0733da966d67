"""The running appliance: the estimation loop, the runtime that wires sources, observer,
recorder and outputs together, the control server, UDP outputs, the systemd watchdog and
notification, logging and timing.

May import: anything of the project (it is part of the composition root).
"""
