"""REST routes under /api, one module per resource, sharing the dependencies of :mod:`.deps`."""
