"""Maps between shapes: conversions (Eq. 1, 2, 5), nearest neighbours, soft maps between
samples, the map network and its topologies."""
