"""Hydrodynamics-informed MPC (and PID baseline): motion commands in, thruster forces out."""
