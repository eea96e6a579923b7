"""Map synchronisation: encoding, consistency voting, latent bases, Consistent ZoomOut,
ZoomOut, and adding a shape to a synchronised collection."""
