"""The digital twin: simulated physics standing in for sensors, hands and servos."""
