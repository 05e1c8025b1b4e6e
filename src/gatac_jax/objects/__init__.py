"""Target objects: the procedural training distribution, the YCB proxies, mesh import, surfaces, grasp sets and the
cached library."""
