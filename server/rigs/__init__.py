"""Rig interfaces: one per rig, with the simulated twin and the hardware behind each."""
