"""The simulated magnetic rig: as-built coils, coil drivers and supply, the needle in glycerin,
the rendered top camera, and the plant that ties them to one clock."""
