"""Maps between shapes: conversions (Eq. 1, 2, 5), nearest neighbours, the map network
and its topologies."""
