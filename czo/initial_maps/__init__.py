"""Initial point-wise maps for pairs and networks: automatic, from landmarks, rigid."""
