"""The magnetic rig's physics and control: coil geometry, field models, actuation, localisation."""
