"""The ``boomstate`` command: ``main`` builds the parser and dispatches to one module per
command; ``args`` holds the argument types they share. The one place that prints.

May import: anything of the project.
"""
