"""Draw a `ViewSource` into a viser scene: one toggleable layer per map, cameras, path, bounds.

Scene tree (the names tests and the exported page check):

    /maps/<plugin>              a frame per map (moved aside in the side-by-side layout)
    /maps/<plugin>/own          its geometry in its own colours
    /maps/<plugin>/error        the same geometry coloured by distance to the ground truth
                                (hidden until chosen in the map's panel)
    /maps/<plugin>/free         an octree's free leaves (with `free_space` only; hidden)
    /maps/<plugin>/slice        the map's distance on a horizontal plane (live, on request)
    /ground_truth               the ground-truth mesh (semi-transparent)
    /bounds                     the scene bounds (wireframe box)
    /cameras/<split>/<view>     frustums with their images: train blue, test orange,
                                extrapolation red
    /path                       the camera path in timestamp order (path captures only)

Viser's cameras follow OpenCV (x right, y down, +z forward); repbench's are OpenGL (y up,
looking down -z), so each pose is turned by diag(1, -1, -1) before it is drawn.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.bench.view.layers import Layer
from repbench.bench.view.sources import MapView, ViewSource, panel_text

SPLIT_COLOURS = {"train": (40, 110, 230), "test": (240, 140, 20), "extrapolation": (220, 30, 40)}
GT_COLOUR = (200, 200, 200)
#: the error colours span 0 to this many F-score thresholds (beyond: the top colour)
ERROR_SPAN = 3.0
#: camera images are shrunk to at most this many pixels on their long side
THUMBNAIL_SIDE = 96
OWN, ERROR = "own colours", "distance to ground truth"
_GL_TO_CV = np.diag([1.0, -1.0, -1.0])
# a unit cube (edge 1, centred): the instanced mesh of box layers
_CUBE_V = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)], np.float32)
_CUBE_F = np.array(
    [
        [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
        [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],
    ],
    np.int32,
)  # fmt: skip


@dataclass
class Drawn:
    """What `draw` put into a scene: node names and each map's handles; and the GUI controls
    `add_gui` made, by name ("layout", "ground truth", "<plugin>/colour", ...)."""

    nodes: list[str] = field(default_factory=list)
    maps: dict[str, dict[str, Any]] = field(default_factory=dict)
    controls: dict[str, Any] = field(default_factory=dict)


def error_colours(error: NDArray[np.floating], threshold: float) -> NDArray[np.uint8]:
    """(N, 3) uint8 turbo colours of distances: 0 m blue, `ERROR_SPAN` thresholds and beyond red."""
    from matplotlib import colormaps

    t = np.clip(np.asarray(error, np.float64) / (ERROR_SPAN * threshold), 0.0, 1.0)
    return (colormaps["turbo"](t)[:, :3] * 255.0 + 0.5).astype(np.uint8)


def _add_layer(scene: Any, name: str, layer: Layer, colors: NDArray[np.uint8], visible: bool) -> Any:
    if layer.kind == "points":
        return scene.add_point_cloud(
            name, layer.positions, colors, point_size=layer.point_size, precision="float32", visible=visible
        )
    if layer.kind == "mesh":
        import trimesh

        assert layer.faces is not None
        alpha = np.full((len(colors), 1), 255, np.uint8)
        mesh = trimesh.Trimesh(
            layer.positions, layer.faces, vertex_colors=np.hstack([colors, alpha]), process=False
        )
        return scene.add_mesh_trimesh(name, mesh, visible=visible)
    if layer.kind == "boxes":
        assert layer.sizes is not None
        n = len(layer.positions)
        return scene.add_batched_meshes_simple(
            name,
            _CUBE_V,
            _CUBE_F,
            batched_wxyzs=np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (n, 1)),
            batched_positions=layer.positions,
            batched_scales=layer.sizes,
            batched_colors=colors,
            flat_shading=True,
            visible=visible,
        )
    if layer.kind == "splats":
        assert layer.covariances is not None and layer.opacities is not None
        return scene.add_gaussian_splats(
            name,
            layer.positions,
            layer.covariances,
            colors.astype(np.float32) / 255.0,
            layer.opacities,
            visible=visible,
        )
    raise ValueError(f"unknown layer kind {layer.kind!r}")


def _wxyz(rotation: NDArray[np.floating]) -> NDArray[np.float64]:
    """(4,) unit quaternion (w, x, y, z) of a 3x3 rotation."""
    from viser import transforms

    return np.asarray(transforms.SO3.from_matrix(np.asarray(rotation, np.float64)).wxyz, np.float64)


def _thumbnail(image: NDArray[np.uint8], side: int) -> NDArray[np.uint8]:
    h, w = image.shape[:2]
    step = max(1, int(np.ceil(max(h, w) / side)))
    return np.ascontiguousarray(image[::step, ::step])


def draw_captures(scene: Any, source: ViewSource, drawn: Drawn, *, images: bool = True) -> None:
    """Ground truth, bounds, camera frustums (with images) and the camera path."""
    cap = source.captures
    if cap is None:
        return
    lo, hi = cap.bounds
    scale = float(np.linalg.norm(hi - lo))
    gt = cap.ground_truth
    if gt is not None and len(gt.faces):
        scene.add_mesh_simple(
            "/ground_truth", gt.vertices.astype(np.float32), gt.faces.astype(np.int32),
            color=GT_COLOUR, opacity=0.35, side="double",
        )  # fmt: skip
        drawn.nodes.append("/ground_truth")
    scene.add_box(
        "/bounds",
        color=(120, 120, 120),
        dimensions=tuple(hi - lo),
        wireframe=True,
        position=tuple((lo + hi) / 2),
    )
    drawn.nodes.append("/bounds")
    splits = [("train", cap.train), ("test", cap.test), ("extrapolation", cap.extrapolation)]
    for split, views in splits:
        for i in np.asarray(views, np.int64).tolist():
            camera = cap.cameras[i]
            rot = camera.c2w[:3, :3] @ _GL_TO_CV
            name = f"/cameras/{split}/{i:03d}"
            scene.add_camera_frustum(
                name,
                fov=float(2.0 * np.arctan(camera.height / (2.0 * camera.fy))),
                aspect=camera.width / camera.height,
                scale=0.04 * scale,
                thickness=0.002 * scale,
                color=SPLIT_COLOURS[split],
                image=_thumbnail(cap.rgb[i], THUMBNAIL_SIDE) if images else None,
                wxyz=_wxyz(rot),
                position=camera.c2w[:3, 3],
            )
            drawn.nodes.append(name)
    if cap.timestamps is not None:
        on_path = np.setdiff1d(np.arange(cap.num_views), cap.extrapolation)
        order = on_path[np.argsort(cap.timestamps[on_path], kind="stable")]
        if len(order) >= 2:
            origins = np.stack([cap.cameras[i].c2w[:3, 3] for i in order]).astype(np.float32)
            segments = np.stack([origins[:-1], origins[1:]], 1)
            scene.add_line_segments("/path", segments, (30, 30, 30), thickness=0.003 * scale)
            drawn.nodes.append("/path")


def draw_map(
    scene: Any, view: MapView, threshold: float | None, drawn: Drawn, *, error_layer: bool = True
) -> None:
    """One map: its frame, its own-colour geometry, the error-coloured copy (hidden), free leaves."""
    base = f"/maps/{view.name}"
    frame = scene.add_frame(base, show_axes=False)
    handles: dict[str, Any] = {"frame": frame}
    drawn.nodes.append(base)
    drawn.maps[view.name] = handles
    if not len(view.layer.positions) or (view.layer.faces is not None and not len(view.layer.faces)):
        # an empty geometry has no bounding sphere (three.js logs NaN): the frame alone says "nothing"
        return
    handles["own"] = _add_layer(scene, f"{base}/own", view.layer, view.layer.colors, True)
    drawn.nodes.append(f"{base}/own")
    if error_layer and view.error is not None and threshold is not None:
        handles["error"] = _add_layer(
            scene, f"{base}/error", view.layer, error_colours(view.error, threshold), False
        )
        drawn.nodes.append(f"{base}/error")
    if view.layer.free is not None and len(view.layer.free[0]):
        centres, sizes = view.layer.free
        free = Layer(
            "boxes",
            "free leaves",
            centres,
            np.tile(np.array([120, 220, 120], np.uint8), (len(centres), 1)),
            sizes=sizes,
        )
        handles["free"] = _add_layer(scene, f"{base}/free", free, free.colors, False)
        drawn.nodes.append(f"{base}/free")


def draw(server: Any, source: ViewSource, *, error_layers: bool = True, images: bool = True) -> Drawn:
    """Every map and the captures into `server.scene`; the camera starts looking at the bounds."""
    scene = server.scene
    scene.set_up_direction("+z")
    drawn = Drawn()
    for view in source.maps:
        draw_map(scene, view, source.threshold, drawn, error_layer=error_layers)
    draw_captures(scene, source, drawn, images=images)
    lo, hi = _extent(source)
    centre = (lo + hi) / 2
    server.initial_camera.look_at = centre
    server.initial_camera.position = centre + np.array([1.2, -1.6, 1.0]) * float(np.max(hi - lo))
    return drawn


def _extent(source: ViewSource) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    if source.captures is not None:
        lo, hi = source.captures.bounds
        return np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    pts = [m.layer.positions for m in source.maps if len(m.layer.positions)]
    if not pts:
        return np.full(3, -1.0), np.full(3, 1.0)
    allp = np.concatenate(pts).astype(np.float64)
    lo, hi = allp.min(0), allp.max(0)
    return lo, np.maximum(hi, lo + 1e-3)


def add_gui(server: Any, source: ViewSource, drawn: Drawn) -> None:
    """Per map a folder: what is drawn, its result row, visibility and the colour mode; a
    layout choice (overlaid on the ground truth, or side by side); notes on what is missing."""
    gui = server.gui
    lo, hi = _extent(source)
    step = float((hi - lo)[0]) * 1.3
    layout = gui.add_dropdown("layout", ("overlaid", "side by side"), initial_value="overlaid")
    drawn.controls["layout"] = layout

    @layout.on_update
    def _(_: Any) -> None:
        for k, name in enumerate(drawn.maps):
            offset = k * step if layout.value == "side by side" else 0.0
            drawn.maps[name]["frame"].position = (offset, 0.0, 0.0)

    if "/ground_truth" in drawn.nodes:
        gt_box = gui.add_checkbox("ground truth", initial_value=True)
        drawn.controls["ground truth"] = gt_box

        @gt_box.on_update
        def _(_: Any) -> None:
            handle = server.scene.get_handle_by_name("/ground_truth")
            if handle is not None:
                handle.visible = gt_box.value

    for view in source.maps:
        _map_panel(gui, server.scene, view, source, drawn)
    if source.notes:
        with gui.add_folder("notes"):
            gui.add_markdown("  \n".join(source.notes))


def _map_panel(gui: Any, scene: Any, view: MapView, source: ViewSource, drawn: Drawn) -> None:
    handles = drawn.maps[view.name]
    with gui.add_folder(view.name):
        text = [f"*{view.layer.label}*", *view.layer.notes, panel_text(view.row)]
        if "error" in handles and source.threshold is not None:
            text.append(
                f"error colours: turbo from 0 (blue) to {ERROR_SPAN:g} x the F-score threshold "
                f"({ERROR_SPAN * source.threshold * 1000:.3g} mm, red), the distance of each "
                f"{'box centre' if view.layer.kind == 'boxes' else 'point or vertex'} to the "
                "nearest ground-truth surface sample"
            )
        gui.add_markdown("  \n".join(text))
        shown = gui.add_checkbox("visible", initial_value=True)
        modes = (OWN, ERROR) if "error" in handles else (OWN,)
        mode = gui.add_dropdown("colour", modes, initial_value=OWN)
        drawn.controls[f"{view.name}/visible"], drawn.controls[f"{view.name}/colour"] = shown, mode

        def refresh(_: Any) -> None:
            if "own" in handles:
                handles["own"].visible = shown.value and mode.value == OWN
            if "error" in handles:
                handles["error"].visible = shown.value and mode.value == ERROR

        shown.on_update(refresh)
        mode.on_update(refresh)
        if callable(getattr(view.rep, "distance", None)) and source.captures is not None:
            _slice_controls(gui, scene, view, source, drawn)
        if "free" in handles:
            free = gui.add_checkbox("free space", initial_value=False)
            drawn.controls[f"{view.name}/free space"] = free

            @free.on_update
            def _(_: Any) -> None:
                handles["free"].visible = free.value


#: cells along each side of the distance slice
SLICE_CELLS = 96


def distance_slice(
    rep: Any, bounds: NDArray[np.floating], height: float, cells: int = SLICE_CELLS
) -> tuple[NDArray[np.float32], NDArray[np.float32], float]:
    """The map's `distance` on a horizontal plane z = `height` across the bounds.

    Returns:
        points: (cells^2, 3) float32 cell centres on the plane, metres.
        distance: (cells^2,) float32 the map's answers, metres (signed where the map is).
        cell: the cells' edge in metres (the larger of the two sides' steps).
    """
    lo, hi = np.asarray(bounds, np.float64)
    step = (hi[:2] - lo[:2]) / cells
    ij = np.stack(np.meshgrid(np.arange(cells), np.arange(cells), indexing="ij"), -1).reshape(-1, 2)
    xy = lo[:2] + (ij + 0.5) * step
    pts = np.column_stack([xy, np.full(len(xy), height)])
    return pts.astype(np.float32), np.asarray(rep.distance(pts), np.float32), float(step.max())


def slice_colours(distance: NDArray[np.floating], span: float, signed: bool) -> NDArray[np.uint8]:
    """Colours of distances: unsigned turbo over [0, span]; signed coolwarm over [-span, span]
    (blue inside, red outside, white on the surface)."""
    from matplotlib import colormaps

    d = np.asarray(distance, np.float64)
    if signed:
        t, cmap = np.clip(0.5 + d / (2 * span), 0.0, 1.0), colormaps["coolwarm"]
    else:
        t, cmap = np.clip(d / span, 0.0, 1.0), colormaps["turbo"]
    return (cmap(t)[:, :3] * 255.0 + 0.5).astype(np.uint8)


def _slice_controls(gui: Any, scene: Any, view: MapView, source: ViewSource, drawn: Drawn) -> None:
    """A checkbox and a height slider: the map's distance field on a horizontal plane."""
    assert source.captures is not None
    bounds = source.captures.bounds
    lo, hi = float(bounds[0, 2]), float(bounds[1, 2])
    span = 0.25 * float(np.linalg.norm(bounds[1] - bounds[0]))
    signed = bool(getattr(view.rep, "distance_signed", False))
    on = gui.add_checkbox("distance slice", initial_value=False)
    height = gui.add_slider(
        "slice height (m)", min=lo, max=hi, step=(hi - lo) / 100, initial_value=(lo + hi) / 2
    )
    drawn.controls[f"{view.name}/slice"], drawn.controls[f"{view.name}/slice height"] = on, height
    gui.add_markdown(
        f"{'signed' if signed else 'unsigned'} distance of the map on a {SLICE_CELLS}x{SLICE_CELLS} plane: "
        + ("blue inside, red outside" if signed else f"turbo from 0 to {span * 100:.3g} cm")
    )
    name = f"/maps/{view.name}/slice"

    def redraw(_: Any) -> None:
        if not on.value:
            handle = scene.get_handle_by_name(name)
            if handle is not None:
                handle.remove()
            return
        pts, dist, cell = distance_slice(view.rep, bounds, float(height.value))
        scene.add_point_cloud(
            name,
            pts,
            slice_colours(dist, span, signed),
            point_size=cell,
            point_shape="square",
            point_shading="flat",
        )

    on.on_update(redraw)
    height.on_update(redraw)
