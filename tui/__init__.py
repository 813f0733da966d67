"""The terminal client of a running boomstate appliance."""
