"""The conformance suite: what every representation plugin must do.

Built-in plugins run it parametrized over the registry (`tests/core/test_conformance.py`).
A third-party author runs it on their own plugin::

    from repbench.core.conformance import ConformanceSuite

    class TestMyMap(ConformanceSuite):
        representation = MyMap          # the class
        profile = "smoke"               # Params from MyMap.profiles["smoke"]

Each test builds on a tiny analytic capture made in memory: a sphere, 12 views 32 pixels wide
and 24 high (not square, so a render with height and width swapped fails). Renders are checked
by `repbench.core.outputs.check_render` and saves by `check_saved`, the checks `repbench run`
applies, so a failure here reads as it would in a run's row.

A plugin with the optional `Incremental` capability (`begin`/`integrate`) is also checked
online: the train frames integrated one by one give `build`'s map (query within the class's
`incremental_tolerance`), a map of zero frames answers "empty" with every capability it has,
and a bad frame (non-finite pose, wrong-size depth, repeated or earlier timestamp) raises an
`InputError` naming the frame and the field and leaves the map as it was.
"""

from __future__ import annotations

import contextlib
import dataclasses
import re
import typing
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest

from repbench.core.camera import Camera, look_at
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError, ParamError
from repbench.core.incremental import Frame, Incremental, stream_frames, stream_header
from repbench.core.outputs import PluginOutputError, check_render, check_saved
from repbench.core.params import RepParams
from repbench.core.representation import (
    Distance,
    HasSurface,
    Renderable,
    Representation,
    contract_problems,
    distance_is_signed,
)

#: the fixture's image size, (height, width): not square, so swapped axes show
TINY_SIZE = (24, 32)


def tiny_captures() -> CaptureSet:
    """The conformance fixture: an analytic sphere, 12 views of `TINY_SIZE` (9 train, 3 test)."""
    from repbench.core.analytic import analytic_captures

    h, w = TINY_SIZE
    return analytic_captures("sphere", size=0.5, views=12, width=w, height=h)


#: the background colour of `grey_captures`
GREY = np.array([0.5, 0.25, 0.75], np.float32)


def grey_captures() -> CaptureSet:
    """`tiny_captures` with a non-white background (`GREY`) wherever the object is not."""
    caps = tiny_captures()
    rgb = caps.rgb.copy()
    rgb[~caps.mask] = np.round(GREY * 255).astype(np.uint8)
    return dataclasses.replace(caps, rgb=rgb, background=GREY.copy())


def looking_away(captures: CaptureSet) -> Camera:
    """The first test camera turned around: it sees nothing inside the capture's bounds."""
    cam = captures.cameras[int(captures.test[0])]
    centre = captures.bounds.mean(axis=0)
    c2w = look_at(cam.origin, 2 * cam.origin - centre, np.array([0.0, 0.0, 1.0]))
    return dataclasses.replace(cam, c2w=c2w)


def query_points(captures: CaptureSet, n: int = 2000, seed: int = 0) -> np.ndarray:
    """(n, 3) float64 points uniform in the capture bounds, plus the centre and a far point."""
    rng = np.random.default_rng(seed)
    lo, hi = captures.bounds
    pts = rng.uniform(lo, hi, size=(n, 3))
    pts[0] = (lo + hi) / 2
    pts[1] = hi + 10 * (hi - lo)  # far outside the bounds: must still answer
    return pts


def save_alone(rep: Representation, folder: Path) -> Path:
    """`rep.save(folder/save/maps/map<suffix>)`, checked by `check_saved`, and the saved path.

    `folder` must be empty. Anything but the map that appears under `folder/save` (a sidecar
    beside the map, a file one folder up) or in `folder/cwd`, the working directory during
    the call, fails with the names of the stray files.
    """
    root, cwd = folder / "save", folder / "cwd"
    given = root / "maps" / f"map{rep.suffix}"
    given.parent.mkdir(parents=True)
    cwd.mkdir()
    with contextlib.chdir(cwd):
        returned = rep.save(given)
    stray = sorted(p.name for p in cwd.iterdir())
    if stray:
        raise PluginOutputError(
            f"save({given}) also wrote {', '.join(stray)} in the working directory: a map is the "
            "one file (or one directory) at the path save() is given"
        )
    return check_saved(returned, given, root)


def render_checked(rep: Representation, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """`rep.render(camera)` checked by `check_render` (dtype, shape, range, depth's NaN rule)."""
    assert isinstance(rep, Renderable)
    rgb, depth = rep.render(camera)
    return check_render(rgb, depth, camera)


def assert_load_refuses(rep_cls: type[Representation], path: Path, what: str) -> None:
    """`rep_cls.load(path)` raises an `InputError` whose message names the file."""
    try:
        rep_cls.load(path)
    except InputError as exc:
        if path.name not in str(exc):
            pytest.fail(f"load() of {what} raised an InputError that does not name {path.name}: {exc}")
        return
    except Exception as exc:
        pytest.fail(
            f"load() of {what} raised {type(exc).__name__}: {exc}; expected an InputError naming "
            f"{path.name} (a bad file is an InputError, never a crash)"
        )
    pytest.fail(f"load() of {what} returned a map; expected an InputError naming {path.name}")


def bad_values(params_cls: type[RepParams]) -> list[tuple[str, Any]]:
    """(field, value) pairs that the field's declared bounds or type must reject."""
    out: list[tuple[str, Any]] = []
    hints = typing.get_type_hints(params_cls)
    for f in dataclasses.fields(params_cls):
        m, tp = f.metadata, hints[f.name]
        if m.get("gt") is not None:
            out.append((f.name, tp(m["gt"]) if tp in (int, float) else m["gt"]))
        elif m.get("ge") is not None:
            out.append((f.name, tp(m["ge"] - 1) if tp in (int, float) else m["ge"] - 1))
        if m.get("lt") is not None:
            out.append((f.name, tp(m["lt"]) if tp in (int, float) else m["lt"]))
        elif m.get("le") is not None:
            out.append((f.name, tp(m["le"] + 1) if tp in (int, float) else m["le"] + 1))
        if m.get("choices") or typing.get_origin(tp) is typing.Literal:
            out.append((f.name, "__not_a_choice__"))
        if tp in (int, float):
            out.append((f.name, "not-a-number"))
    return out


class ConformanceSuite:
    """Subclass with `representation` set (or override the `rep_cls` fixture)."""

    representation: ClassVar[type[Representation] | None] = None
    profile: ClassVar[str] = "smoke"

    @pytest.fixture
    def rep_cls(self) -> type[Representation]:
        if self.representation is None:
            pytest.skip("ConformanceSuite subclass sets no representation")
        return self.representation

    @pytest.fixture
    def captures(self) -> CaptureSet:
        return tiny_captures()

    @pytest.fixture
    def built(self, rep_cls: type[Representation], captures: CaptureSet) -> Representation:
        rep = rep_cls(rep_cls.profile_params(self.profile))
        rep.build(captures)
        return rep

    # ------------------------------------------------------------------ metadata
    def test_metadata(self, rep_cls: type[Representation]) -> None:
        # the same checks, with the same message, as `Registry.add`
        problems = contract_problems(rep_cls)
        assert not problems, "; ".join(problems)

    def test_applicable_to_an_object_capture(
        self, rep_cls: type[Representation], captures: CaptureSet
    ) -> None:
        # one object seen from outside is the setting every representation must handle; a
        # plugin that says otherwise here would never be measured
        reason = rep_cls.not_applicable(captures.train_set())
        assert reason is None, f"{rep_cls.name}.not_applicable on a sphere capture: {reason!r}"

    def test_bad_params_name_the_field(self, rep_cls: type[Representation]) -> None:
        for name, value in bad_values(rep_cls.Params):
            with pytest.raises(ParamError, match=re.escape(name)):
                if isinstance(value, str) and value == "not-a-number":
                    rep_cls.Params.from_strings({name: value})
                else:
                    rep_cls.Params(**{name: value})
        with pytest.raises(ParamError, match="no_such_param"):
            rep_cls.Params.from_strings({"no_such_param": "1"})

    # ------------------------------------------------------------------ query
    def test_query_shape_dtype_range(self, built: Representation, captures: CaptureSet) -> None:
        pts = query_points(captures)
        occ = built.query(pts)
        assert isinstance(occ, np.ndarray) and occ.shape == (len(pts),) and occ.dtype == np.float32
        assert np.isfinite(occ).all() and (occ >= 0).all() and (occ <= 1).all()
        assert built.query(pts.astype(np.float32)).shape == (len(pts),)
        assert built.query(np.zeros((0, 3))).shape == (0,)

    def test_query_rejects_bad_input(self, built: Representation) -> None:
        with pytest.raises(InputError, match=r"\(N, 3\)"):
            built.query(np.zeros((4, 2)))
        with pytest.raises(InputError, match="NaN"):
            built.query(np.array([[0.0, np.nan, 0.0]]))

    # ------------------------------------------------------------------ files
    def test_save_load_round_trip(self, built: Representation, captures: CaptureSet, tmp_path: Path) -> None:
        # save_alone fails on anything written beside the map (sidecars, temp files)
        path = save_alone(built, tmp_path)
        assert path.is_file(), f"save() must write a file at the path it is given, {path}"
        assert built.size() == path.stat().st_size, "size() must equal the saved file's bytes"
        loaded = type(built).load(path)
        pts = query_points(captures)
        np.testing.assert_array_equal(loaded.query(pts), built.query(pts))
        assert loaded.size() == built.size()

    def test_render_after_load_is_identical(
        self, built: Representation, captures: CaptureSet, tmp_path: Path
    ) -> None:
        if not isinstance(built, Renderable):
            pytest.skip(f"{built.name} does not render")
        loaded = type(built).load(save_alone(built, tmp_path))
        assert isinstance(loaded, Renderable)
        cam = captures.cameras[int(captures.test[0])]
        (rgb, depth), (rgb_l, depth_l) = render_checked(built, cam), render_checked(loaded, cam)
        np.testing.assert_array_equal(_nan0(rgb_l), _nan0(rgb), err_msg="a loaded map renders other colours")
        np.testing.assert_array_equal(
            _nan0(depth_l), _nan0(depth), err_msg="a loaded map renders other depths"
        )

    def test_load_rejects_garbage(self, rep_cls: type[Representation], tmp_path: Path) -> None:
        files = {"garbage": b"this is not a " + rep_cls.name.encode() + b" file\x00\x01", "empty": b""}
        for what, data in files.items():
            bad = tmp_path / f"{what}{rep_cls.suffix}"
            bad.write_bytes(data)
            assert_load_refuses(rep_cls, bad, f"a file of {what} bytes")
        with pytest.raises((InputError, FileNotFoundError)):
            rep_cls.load(tmp_path / f"missing{rep_cls.suffix}")

    def test_load_rejects_a_truncated_file(self, built: Representation, tmp_path: Path) -> None:
        # a map cut short (a full disk, a copy interrupted) is bad input, not a crash
        data = save_alone(built, tmp_path / "saved").read_bytes()
        for keep in sorted({len(data) // 2, min(16, len(data) - 1)}):
            cut = tmp_path / f"truncated{keep}{built.suffix}"
            cut.write_bytes(data[:keep])
            assert_load_refuses(type(built), cut, f"the saved map cut to {keep} of its {len(data)} bytes")

    # ------------------------------------------------------------------ capabilities
    def test_render(self, built: Representation, captures: CaptureSet) -> None:
        if not isinstance(built, Renderable):
            pytest.skip(f"{built.name} does not render")
        cam = captures.cameras[int(captures.test[0])]
        # float32 (H, W, 3) in [0, 1] and (H, W) depth > 0 or NaN, with what came instead
        render_checked(built, cam)

    @pytest.fixture
    def grey_built(self, rep_cls: type[Representation]) -> Representation:
        """Built on `grey_captures`: a background that is not the usual white."""
        rep = rep_cls(rep_cls.profile_params(self.profile))
        rep.build(grey_captures())
        return rep

    def test_render_background_where_empty(
        self, rep_cls: type[Representation], grey_built: Representation
    ) -> None:
        # a view that sees nothing of the map shows the capture's background and NaN depth
        if not isinstance(grey_built, Renderable):
            pytest.skip(f"{rep_cls.name} does not render")
        _assert_empty_view(grey_built, "built")

    def test_loaded_render_keeps_background(self, grey_built: Representation, tmp_path: Path) -> None:
        # the background is part of the map: the file keeps it
        if not isinstance(grey_built, Renderable):
            pytest.skip(f"{grey_built.name} does not render")
        loaded = type(grey_built).load(save_alone(grey_built, tmp_path))
        _assert_empty_view(loaded, "loaded")

    def test_surface_points(self, built: Representation) -> None:
        if not isinstance(built, HasSurface):
            pytest.skip(f"{built.name} has no surface_points")
        pts = built.surface_points(500)
        assert pts.shape == (500, 3) and pts.dtype == np.float32 and np.isfinite(pts).all()

    # ------------------------------------------------------------------ distance (optional)
    def test_distance_shape_dtype_sign(self, built: Representation, captures: CaptureSet) -> None:
        if not isinstance(built, Distance):
            pytest.skip(f"{built.name} has no distance")
        pts = query_points(captures)
        dist = built.distance(pts)
        assert isinstance(dist, np.ndarray) and dist.shape == (len(pts),) and dist.dtype == np.float32
        assert np.isfinite(dist).all(), "distance must be finite everywhere, far points included"
        if not distance_is_signed(built):
            assert (dist >= 0).all(), "an unsigned distance is never negative"
        assert built.distance(pts.astype(np.float32)).shape == (len(pts),)
        assert built.distance(np.zeros((0, 3))).shape == (0,)

    def test_distance_rejects_bad_input(self, built: Representation) -> None:
        if not isinstance(built, Distance):
            pytest.skip(f"{built.name} has no distance")
        with pytest.raises(InputError, match=r"points.*\(N, 3\)"):
            built.distance(np.zeros((4, 2)))
        with pytest.raises(InputError, match=r"points.*NaN"):
            built.distance(np.array([[0.0, np.nan, 0.0]]))
        with pytest.raises(InputError, match=r"points.*NaN"):
            built.distance(np.array([[np.inf, 0.0, 0.0]]))

    def test_distance_save_load_identical(
        self, built: Representation, captures: CaptureSet, tmp_path: Path
    ) -> None:
        if not isinstance(built, Distance):
            pytest.skip(f"{built.name} has no distance")
        loaded = type(built).load(save_alone(built, tmp_path))
        assert isinstance(loaded, Distance)
        pts = query_points(captures)
        np.testing.assert_array_equal(loaded.distance(pts), built.distance(pts))

    # ------------------------------------------------------------------ online (optional)
    @pytest.fixture
    def online(self, rep_cls: type[Representation]) -> Representation:
        """A fresh map of the plugin, skipped unless it has the `Incremental` capability."""
        rep = rep_cls(rep_cls.profile_params(self.profile))
        if not isinstance(rep, Incremental):
            pytest.skip(f"{rep_cls.name} is not incremental (no begin/integrate)")
        return rep

    def test_online_matches_build(
        self, online: Representation, built: Representation, captures: CaptureSet
    ) -> None:
        tol = type(online).incremental_tolerance
        if tol is None:
            pytest.skip(
                f"{online.name}.incremental_tolerance is None: its online map differs from build by "
                "design (see the class doc)"
            )
        assert isinstance(online, Incremental)
        online.begin(stream_header(captures))
        for frame in stream_frames(captures):
            online.integrate(frame)
        pts = query_points(captures)
        diff = float(np.abs(online.query(pts) - built.query(pts)).max())
        assert diff <= tol, (
            f"integrating the train frames one by one gives a map whose query differs from build's "
            f"by {diff:.4g} (> incremental_tolerance {tol})"
        )

    def test_online_zero_frames_is_empty(
        self, online: Representation, built: Representation, tmp_path: Path
    ) -> None:
        # before its first frame a robot's map must answer, not raise: nothing is known yet
        assert isinstance(online, Incremental)
        grey = grey_captures()
        online.begin(stream_header(grey))
        pts = query_points(grey)
        occ = online.query(pts)
        assert occ.shape == (len(pts),) and occ.dtype == np.float32
        assert len(np.unique(occ)) == 1 and 0.0 <= occ[0] <= 0.5, (
            f"a map of zero frames must answer one 'no evidence' value everywhere (0 free or 0.5 "
            f"unknown), got {np.unique(occ)[:5]}"
        )
        if isinstance(online, HasSurface):
            sp = online.surface_points(100)
            assert sp.shape == (0, 3) and sp.dtype == np.float32, (
                f"surface_points of a map of zero frames must be (0, 3) float32, got {sp.shape} {sp.dtype}"
            )
        if isinstance(online, Renderable):
            rgb, depth = render_checked(online, grey.cameras[int(grey.test[0])])
            assert (rgb == GREY).all(), "a map of zero frames renders the header's background"
            assert np.isnan(depth).all(), "a map of zero frames has NaN depth everywhere"
        if isinstance(online, Distance):
            dist = online.distance(pts)
            assert dist.shape == (len(pts),) and dist.dtype == np.float32
            assert np.isposinf(dist).all(), "a map of zero frames has no surface: distance +inf"
        path = save_alone(online, tmp_path)
        assert online.size() == path.stat().st_size, "size() must equal the saved file's bytes"
        assert online.size() < built.size(), "a map of zero frames is smaller than a built one"
        loaded = type(online).load(path)
        np.testing.assert_array_equal(loaded.query(pts), occ)

    def test_online_refuses_bad_frames(self, online: Representation, captures: CaptureSet) -> None:
        assert isinstance(online, Incremental)
        online.begin(stream_header(captures))
        frames = list(stream_frames(captures))
        for frame in frames[:2]:
            online.integrate(frame)
        pts = query_points(captures)
        before = online.query(pts)
        last, nxt = frames[1], frames[2]
        bad_pose = nxt.camera.c2w.copy()
        bad_pose[0, 3] = np.nan
        bad: list[tuple[str, Frame]] = [
            ("pose", dataclasses.replace(nxt, camera=dataclasses.replace(nxt.camera, c2w=bad_pose))),
            ("depth", dataclasses.replace(nxt, depth=nxt.depth[:-1])),
            ("timestamp", dataclasses.replace(nxt, timestamp=last.timestamp)),
            ("timestamp", dataclasses.replace(nxt, timestamp=frames[0].timestamp)),
        ]
        for field, frame in bad:
            with pytest.raises(InputError, match=rf"frame {frame.index}\b.*{field}"):
                online.integrate(frame)
            np.testing.assert_array_equal(
                online.query(pts), before, err_msg=f"a frame refused for its {field} changed the map"
            )
        online.integrate(nxt)  # the refused frames left the stream where it was


def _nan0(a: np.ndarray) -> np.ndarray:
    return np.nan_to_num(a, nan=-1.0)


def _assert_empty_view(rep: Representation, what: str) -> None:
    """`rep`, built on `grey_captures`, renders `looking_away` as all background, depth NaN."""
    rgb, depth = render_checked(rep, looking_away(grey_captures()))
    assert (rgb == GREY).all(), f"{what}: pixels where nothing is hit must be the capture's background"
    assert np.isnan(depth).all(), f"{what}: depth must be NaN where nothing is hit"
