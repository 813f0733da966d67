"""boomstate: a virtual-sensor appliance for hydraulically actuated cranes."""

__version__ = "0.1.0"
