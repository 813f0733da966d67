"""Sensor sources: the digital twin, recordings, and (later) CAN and UDP."""
