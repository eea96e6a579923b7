"""Geometry of one shape: meshes, Laplacians, eigenbases, sampling, geodesics,
descriptors."""
