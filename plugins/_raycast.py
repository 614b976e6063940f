"""Triangle meshes in Open3D's `RaycastingScene`, shared by poisson_mesh and tsdf.

`raycasting_scene` builds the scene of a mesh (float32 vertices, uint32 triangles, as Open3D's
tensor API wants them); `render_mesh` casts a camera's rays into it and colours each hit with
the barycentric mix of the hit triangle's vertex colours.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.core.camera import Camera


def raycasting_scene(vertices: NDArray[np.floating], faces: NDArray[np.integer]) -> Any:
    """An Open3D `RaycastingScene` holding one mesh: vertices (V, 3) metres, faces (F, 3)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(vertices, np.float32)),
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(faces, np.uint32)),
    )
    return scene


#: a rendered view: rgb (H, W, 3) float32 in [0, 1], depth (H, W) float32 metres
RgbDepth = tuple[NDArray[np.float32], NDArray[np.float32]]


def render_mesh(
    scene: Any, faces: NDArray[np.integer], colors: NDArray[np.uint8], camera: Camera, bg: Any
) -> RgbDepth:
    """Ray-cast every pixel of `camera` into the mesh of `scene`.

    Args:
        scene: `raycasting_scene(vertices, faces)`, or None for a mesh without faces.
        faces: (F, 3) the scene's triangles. colors: (V, 3) uint8 vertex colours.
        camera: the view. bg: (3,) float32 colour of pixels that hit nothing.

    Returns:
        rgb (H, W, 3) float32 in [0, 1]; depth (H, W) float32 metres along the optical axis
        (`Camera.rays` scales directions so Open3D's `t_hit` is the depth), NaN on a miss.
    """
    h, w = camera.height, camera.width
    rgb = np.broadcast_to(bg, (h * w, 3)).astype(np.float32)
    depth = np.full(h * w, np.nan, np.float32)
    if scene is not None and len(faces):
        import open3d as o3d

        o, d = camera.rays()
        rays = o3d.core.Tensor.from_numpy(np.concatenate([o, d], 1).astype(np.float32))
        ans = scene.cast_rays(rays)
        t = ans["t_hit"].numpy()
        hit = np.isfinite(t)
        tri = faces[ans["primitive_ids"].numpy()[hit].astype(np.int64)]
        uv = ans["primitive_uvs"].numpy()[hit].astype(np.float32)
        bary = np.stack([1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], 1)[:, :, None]
        cols = colors.astype(np.float32) / 255.0
        rgb[hit] = np.clip((cols[tri] * bary).sum(1), 0, 1)
        depth[hit] = t[hit]
    return rgb.reshape(h, w, 3), depth.reshape(h, w)
