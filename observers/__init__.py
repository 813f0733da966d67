"""State observers of the crane (UKF, particle filters) and the crane model they share."""
