"""The `repbench` command line: list, capture, run, sweep, suite, report, view.

Exit codes: 0 success, 1 a plugin failed, 2 bad input (a message naming the problem, no
traceback). Machine-readable output (`--json`) goes to stdout, progress to stderr.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from repbench.cli.options import EXIT_INTERRUPTED, input_errors_exit_2
from repbench.cli.run import report_cmd, run_cmd
from repbench.cli.suite import suite_cmd
from repbench.cli.sweep import sweep_cmd
from repbench.cli.view import view_cmd
from repbench.core.errors import InputError


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="repbench")
def main() -> None:
    """Compare 3D map representations on one shared set of simulated captures."""


@main.command("list")
@click.option("--json", "as_json", is_flag=True, help="Print JSON on stdout for scripts.")
@click.option("--errors/--no-errors", default=True, help="Show plugins that failed to load.")
@click.option("--allow-errors", is_flag=True, help="Exit 0 even when a plugin failed to load (still listed).")
def list_cmd(as_json: bool, errors: bool, allow_errors: bool) -> None:
    """List every registered representation: description, parameters, capabilities.

    Exits 1 when any plugin failed to load (an import error, a bad class, an entry point that
    registered nothing), so a plugin that vanished fails a script or CI step; `--allow-errors`
    lists the same and exits 0.
    """
    from repbench.cli.listing import describe_registry, format_registry, load_errors_text
    from repbench.core.registry import load_registry

    registry = load_registry()
    if as_json:
        click.echo(json.dumps(describe_registry(registry), indent=2))
    else:
        click.echo(format_registry(registry, show_errors=errors), nl=False)
    if registry.errors and not allow_errors:
        click.echo(load_errors_text(registry), err=True)
        sys.exit(1)


def _path_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """The camera path's options of `repbench capture`, each named as its `CaptureOptions` field."""
    for decorator in reversed(_PATH_OPTIONS):
        func = decorator(func)
    return func


_PATH_OPTIONS = (
    click.option(
        "--path",
        "path",
        default=None,
        metavar="hemisphere|orbit|mobile|wrist",
        help="Camera path (default: the scene's own, else hemisphere, the paper's).",
    ),
    click.option(
        "--elevation",
        "orbit_elevation_deg",
        default=30.0,
        show_default=True,
        help="Orbit: ring elevation, degrees.",
    ),
    click.option(
        "--camera-height",
        type=float,
        default=None,
        help="Mobile: camera height in metres (default: scale-free).",
    ),
    click.option(
        "--wrist-tilt",
        "wrist_tilt_deg",
        default=60.0,
        show_default=True,
        help="Wrist: degrees below the horizontal.",
    ),
    click.option(
        "--frame-rate",
        "frame_rate_hz",
        default=10.0,
        show_default=True,
        help="Frames per second along a path.",
    ),
    click.option(
        "--extrapolation-views",
        type=int,
        default=None,
        help="Held-out views off the path (default: none on the hemisphere, else as many as the test views).",
    ),
    click.option(
        "--extrapolation-turn",
        "extrapolation_turn_deg",
        type=float,
        default=None,
        help="Their turn about the vertical, degrees (default: a quarter of the horizontal field of view).",
    ),
)


@main.command("capture")
@click.argument("out", type=click.Path(path_type=Path))
@click.option(
    "--object",
    "obj",
    default=None,
    help="A pybullet_data name, a .urdf path, or a mesh file (.obj/.stl/.ply)  [default: r2d2.urdf]",
)
@click.option(
    "--scene",
    "scene",
    default=None,
    help="A scene preset (r2d2, tabletop, room) or a .json/.toml scene file (docs/scenes.md); not with --object.",
)
@click.option("--views", default=106, show_default=True, help="Number of camera poses (frames along a path).")
@click.option(
    "--size",
    default="100",
    show_default=True,
    callback=lambda ctx, param, value: parse_size(value),
    help="Image size in pixels: N (N x N) or WxH, e.g. 640x480.",
)
@click.option("--fov", "fov_deg", default=17.70, show_default=True, help="Vertical field of view, degrees.")
@click.option(
    "--radius", type=float, default=None, help="Camera distance in metres (default: fit the object)."
)
@click.option("--ground/--no-ground", default=True, show_default=True, help="Add a ground plane.")
@click.option(
    "--test-fraction", default=0.1, show_default=True, help="Fraction of views held out for testing."
)
@click.option("--seed", default=0, show_default=True, help="Seed of the pose offset and the split.")
@_path_options
@click.option(
    "--noise",
    default="none",
    show_default=True,
    metavar="MODEL",
    help="Sensor model on the train views: none, kinect, structured_light, realsense, stereo, "
    "lidar, low, high; NAME:field=value,... (e.g. kinect:scale=2); or a JSON file.",
)
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["repbench", "tum", "replica", "scannet"]),
    default="repbench",
    show_default=True,
    help="Layout of OUT: repbench's transforms.json, or the TUM RGB-D, Replica (NICE-SLAM) or "
    "ScanNet export layout (no masks or ground truth kept; the split in repbench_split.json).",
)
@click.option("--force", is_flag=True, help="Replace OUT if it exists.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    default=None,
    help="Render processes (the same files whatever the number)  [default: the CPUs this process may use; 1 under 4 megapixels in all]",
)
@input_errors_exit_2
def capture_cmd(
    out: Path,
    obj: str | None,
    scene: str | None,
    views: int,
    size: tuple[int, int],
    fov_deg: float,
    radius: float | None,
    ground: bool,
    test_fraction: float,
    seed: int,
    noise: str,
    fmt: str,
    force: bool,
    as_json: bool,
    workers: int | None,
    **path_options: Any,
) -> None:
    """Render a capture set of an object or a scene with PyBullet (headless TinyRenderer) into OUT.

    The camera path: the paper's hemisphere, an orbit ring, a mobile base's camera driving a
    loop, or a wrist camera's sweep over the table top; along a path the frames are stored in
    path order with timestamps, every k-th frame is held out (interpolation) and the views off
    the path (extrapolation) are held out beside them. At most 10000 views, 4096 pixels a side
    and 2^27 pixels in all (about 1.1 GB in memory); a progress bar on stderr when it is a
    terminal. With `--format tum|replica|scannet` OUT is in that layout instead, as a recorded
    sequence would be (what `repbench run --captures OUT` reads back: a known answer for a
    pipeline that reads those layouts).
    """
    from repbench.datasets.formats import check_output_folder

    check_output_folder(out)
    opts = _capture_options(
        obj,
        scene,
        noise,
        views=views,
        width=size[0],
        height=size[1],
        fov_deg=fov_deg,
        radius=radius,
        ground=ground,
        test_fraction=test_fraction,
        seed=seed,
        **path_options,
    )
    _write_locked(out, force, lambda: _capture(out, opts, fmt, as_json, workers))


def _capture_options(obj: str | None, scene: str | None, noise: str, **fields: Any) -> Any:
    """The `CaptureOptions` of `repbench capture`'s options (`fields`: the rest, each named as
    its field), after the noise model and the object/scene choice are checked.

    Raises:
        InputError: a bad noise model, or both --object and --scene.
    """
    from repbench.datasets.pybullet_capture import CaptureOptions
    from repbench.datasets.sensor_noise import parse_noise

    model = parse_noise(noise)  # a bad model exits 2 before anything is rendered
    if obj is not None and scene is not None:
        raise InputError(f"--scene {scene!r} and --object {obj!r}: give one of them, not both")
    return CaptureOptions(object=obj or CaptureOptions.object, scene=scene, noise=model, **fields)


def _write_locked(out: Path, force: bool, write: Callable[[], None]) -> None:
    """Call `write` holding the lock of the capture folder `out`: a second capture into OUT
    stops at once (exit 2), an existing OUT needs `force`, and an interrupt exits 130 with
    nothing half-written (the writers are atomic)."""
    from repbench.datasets.formats import output_lock

    try:
        with output_lock(out):
            if out.exists() and not force:
                raise InputError(f"{out} exists; pass --force to replace it")
            write()
    except KeyboardInterrupt:
        # the same rule as run and sweep: exit 130, and nothing half-written (atomic_dir)
        click.echo(f"\ninterrupted: nothing was written to {out}", err=True)
        sys.exit(EXIT_INTERRUPTED)


def _capture(out: Path, opts: Any, fmt: str, as_json: bool, workers: int | None = None) -> None:
    """Render `opts` (`CaptureOptions`) with `workers` processes (None: one per CPU) and save
    the capture in `out` in the layout `fmt` (`capture_cmd` holds the folder's lock around it)."""
    from tqdm import tqdm

    from repbench.datasets.formats import WRITERS, save_captures
    from repbench.datasets.pybullet_capture import generate_captures
    from repbench.datasets.summary import capture_summary, format_summary

    model = opts.noise
    with tqdm(
        total=opts.views, desc="render", unit="view", file=sys.stderr, disable=not sys.stderr.isatty()
    ) as bar:

        def step(done: int, total: int) -> None:
            bar.total = total  # the extrapolation views are rendered after the path's
            bar.update(done - bar.n)

        captures = generate_captures(opts, progress=step, workers=workers)
    try:
        # atomic: on any error the temporary folder is removed
        WRITERS.get(fmt, save_captures)(captures, out)
    except OSError as exc:  # disk full, a read-only mount, quota
        raise InputError(
            f"{out}: cannot write the capture ({exc.strerror or exc}); nothing was written"
        ) from None
    if fmt != "repbench":  # the summary of what OUT holds
        captures = dataclasses.replace(captures, ground_truth=None)
    summary = capture_summary(captures, out)
    if fmt != "repbench":
        summary["format"] = f"{fmt} (no masks or ground truth in this layout)"
    if model is not None:
        summary["noise"] = f"{model.name} (train views; parameters in metadata.noise)"
    click.echo(json.dumps(summary, indent=2) if as_json else format_summary(summary))


def parse_size(text: str) -> tuple[int, int]:
    """(width, height) of `--size`: "N" is N x N, "WxH" is W wide and H high.

    Raises:
        click.BadParameter: anything else (exit 2, naming --size). The range is checked with
            the other capture options (`InputError`, naming width or height).
    """
    parts = str(text).lower().split("x")
    # ASCII digits only: str.isdigit is also true for "²", which int() refuses
    if len(parts) in (1, 2) and all(p.strip().isascii() and p.strip().isdigit() for p in parts):
        w = int(parts[0])
        return w, int(parts[-1])
    raise click.BadParameter(f"{text!r}: expected N or WxH pixels, e.g. 100 or 640x480")


# commands that live in their own modules
for _command in (run_cmd, report_cmd, sweep_cmd, suite_cmd, view_cmd):
    main.add_command(_command)
