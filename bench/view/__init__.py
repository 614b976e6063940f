"""`repbench view`: a run's maps, the ground truth and the cameras in a viser 3D scene.

- `sources`: what is opened (a run folder, one map file with its plugin, a capture folder);
  every map is loaded by its plugin's own loader from the registry.
- `layers`: each map's display geometry, read from its file's open format (points, meshes,
  voxels, octree leaves, Gaussian splats; a density iso-surface of `query` for the rest).
- `scene`: the viser scene tree and the per-map panels.
- `serve`: the live server (a free port, Ctrl-C stops it); `export`: the offline HTML page.

The viewer reads only: the one file it writes is the exported page, where it is asked to.
"""
