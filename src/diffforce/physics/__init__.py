"""The plant: the arm (arms), the surfaces in its task plane (surfaces) and the spring environment (contact)."""
