"""The digital twin: the hydraulic plant (``plant``), the scripted work cycle (``work_cycle``),
the sensor models and source (``source``), and the conditions that make the plant differ from
the nominal crane (``conditions``: payload schedules, wear, a perturbed plant). Of the observers
it uses only the crane model."""
