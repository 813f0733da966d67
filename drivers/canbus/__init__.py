"""The CAN source: the DBC frame layout (``layout``, ``crane.dbc``) and the python-can source
that assembles a cycle's frames into samples (``source``)."""
