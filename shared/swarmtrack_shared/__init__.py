"""swarmtrack common library."""
