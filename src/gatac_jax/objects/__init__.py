"""Target objects: the procedural training distribution, the YCB proxies, mesh import and the cached library."""
