"""Pictures: meshes coloured through maps, error curves."""
