"""Files: meshes, point-wise map and landmark files, result files."""
