"""The UDP source: the wire format (``wire``) and the socket source (``source``)."""
