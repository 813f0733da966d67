"""The digital twin: the hydraulic plant (``plant``), the scripted work cycle (``work_cycle``)
and the sensor models and source (``source``). Of the observers it uses only the crane model."""
