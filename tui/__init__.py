"""The terminal client of a running boomstate appliance (Textual), over its control socket.

May import: ``appliance.core`` (the control protocol and its messages); nothing else of the
project.
"""
