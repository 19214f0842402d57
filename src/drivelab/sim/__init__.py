"""Simulation: the highway-env scenario suite, privileged expert, recorder and PID control."""
