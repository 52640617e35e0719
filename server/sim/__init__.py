"""Physics twins of both rigs: the default when no hardware is configured."""
