"""Realism options, each off by default and each owning its parameters and their checks: the sensor
model (:mod:`.sensing`), actuator limits and rotors (:mod:`.actuation`), the lateral outer loop
(:mod:`.lateral`)."""
