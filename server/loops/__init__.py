"""Control loops of both rigs: one cycle function each, run by a thread (server) or headless."""
