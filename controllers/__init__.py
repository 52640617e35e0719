"""Pure algorithms and models of both rigs: numpy/scipy/torch on arrays, no I/O, no threads.

Nothing here imports from :mod:`server`; every function is testable with arrays alone.
SI units throughout (m, T, A, Pa, rad, s).
"""
