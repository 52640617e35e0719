"""The runtime that owns hardware and time: rigs, simulated twins, loops, store, API, CLI."""
