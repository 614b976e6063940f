"""gaussian_splats: rasterizer against a per-pixel loop, training, files, health, density.

The conformance suite runs on it through the registry (tests/core/test_conformance.py).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from maskless import without_masks

from repbench.core import progress
from repbench.core.camera import Camera, look_at
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError, ParamError
from repbench.core.registry import load_registry
from repbench.plugins.gaussian_splats import gaussians as G
from repbench.plugins.gaussian_splats import ply, raster
from repbench.plugins.gaussian_splats import train as T
from repbench.plugins.gaussian_splats.plugin import GaussianSplatsMap

SMOKE = GaussianSplatsMap.profile_params("smoke")
assert isinstance(SMOKE, GaussianSplatsMap.Params)


def _camera(width: int = 16, height: int = 12) -> Camera:
    c2w = look_at(np.array([0.3, -2.5, 1.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
    return Camera.from_fov(40.0, width, height, c2w)


def _random_gaussians(
    n: int, seed: int, degree: int = 2, opacity_range: tuple[float, float] = (0.05, 0.99)
) -> G.Gaussians:
    gen = torch.Generator().manual_seed(seed)
    u = lambda *s: torch.rand(*s, generator=gen)  # noqa: E731
    opa = opacity_range[0] + (opacity_range[1] - opacity_range[0]) * u(n)
    return G.Gaussians(
        means=(u(n, 3) - 0.5) * 0.8,
        log_scales=torch.log(0.02 + 0.1 * u(n, 3)),
        quats=torch.randn(n, 4, generator=gen),
        opacity_logits=torch.log(opa / (1 - opa)),
        sh_dc=torch.randn(n, 1, 3, generator=gen),
        sh_rest=0.3 * torch.randn(n, G.sh_bases(degree) - 1, 3, generator=gen),
    )


def test_registered_so_the_conformance_suite_runs_on_it() -> None:
    assert load_registry().get("gaussian_splats") is GaussianSplatsMap


# ------------------------------------------------------------------------- rasterizer
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rasterizer_matches_the_per_pixel_reference(seed: int) -> None:
    cam = _camera()
    g = _random_gaussians(60, seed)
    view = raster.View.of(cam)
    proj = raster.project(g, view, 2)
    bg = torch.tensor([0.2, 0.5, 1.0])
    out = raster.rasterize(proj, cam.width, cam.height, bg)
    rgb, depth, alpha = raster.rasterize_reference(proj, cam.width, cam.height, bg)
    np.testing.assert_allclose(out.rgb.numpy(), rgb, atol=2e-6)
    np.testing.assert_allclose(out.alpha.numpy(), alpha, atol=2e-6)
    assert (np.isnan(out.depth.numpy()) == np.isnan(depth)).all()
    np.testing.assert_allclose(np.nan_to_num(out.depth.numpy()), np.nan_to_num(depth), atol=1e-5)
    assert alpha.max() > 0.5 and alpha.min() < 0.5  # both covered and empty pixels were tested


def test_rasterizer_stops_where_the_reference_does_at_low_transmittance() -> None:
    # 40 nearly opaque Gaussians stacked on the view axis: each pixel hits T < 1e-4 early
    cam = _camera(8, 8)
    g = _random_gaussians(40, 3, opacity_range=(0.98, 0.99))
    g.means = torch.zeros(40, 3) + torch.linspace(-0.2, 0.2, 40)[:, None] * torch.tensor([0.0, 1.0, 0.0])
    proj = raster.project(g, raster.View.of(cam), 2)
    out = raster.rasterize(proj, 8, 8, torch.ones(3))
    rgb, _, alpha = raster.rasterize_reference(proj, 8, 8, torch.ones(3))
    np.testing.assert_allclose(out.rgb.numpy(), rgb, atol=2e-6)
    # the rule was exercised: the front pixels stop with T just above T_MIN, never at 0
    assert alpha.max() > 1 - 1e-3 and alpha.max() <= 1 - raster.T_MIN


def _stacked_opaque(n: int = 40) -> G.Gaussians:
    """Nearly opaque Gaussians on the view axis of `_camera`: pixels stop at T < 1e-4, and"""
    g = _random_gaussians(n, 3, opacity_range=(0.98, 0.99))
    g.means = torch.zeros(n, 3) + torch.linspace(-0.2, 0.2, n)[:, None] * torch.tensor([0.0, 1.0, 0.0])
    return g


def _backward_case(case: str) -> tuple[Camera, G.Gaussians]:
    if case == "opaque-stack":
        return _camera(8, 8), _stacked_opaque()
    if case == "clamped":  # wide and above 0.99 opaque: alpha = 0.99 near their centres
        g = _random_gaussians(20, 4, opacity_range=(0.995, 0.9999))
        g.log_scales = g.log_scales + math.log(5.0)
        return _camera(16, 12), g
    return _camera(16, 12), _random_gaussians(60, int(case[-1]))


@pytest.mark.parametrize("case", ["random-0", "random-1", "opaque-stack", "clamped"])
def test_analytic_backward_matches_autograd(case: str) -> None:
    # every output (colour, depth, alpha) weighted at random, so each of the backward's terms
    # (the colour behind a pair, the final transmittance, the clamp) carries gradient
    cam, g0 = _backward_case(case)
    gen = torch.Generator().manual_seed(5)
    w_rgb, w_d, w_a = (torch.rand(cam.height, cam.width, *s, generator=gen) for s in ((3,), (), ()))
    bg = torch.tensor([0.2, 0.5, 1.0])
    grads, outs = [], []
    for fn in (raster.rasterize, raster.rasterize_autograd):
        g = T.make_params(g0)
        out = fn(raster.project(g, raster.View.of(cam), 2), cam.width, cam.height, bg)
        loss = (out.rgb * w_rgb).sum() + (torch.nan_to_num(out.depth) * w_d).sum() + (out.alpha * w_a).sum()
        grads.append(torch.autograd.grad(loss, list(g.tensors().values())))
        outs.append(out)
    assert torch.equal(outs[0].rgb, outs[1].rgb) and torch.equal(outs[0].alpha, outs[1].alpha)
    for name, a, b in zip(g0.tensors(), *grads, strict=True):
        assert b.abs().max() > 0, name
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5 * float(b.abs().max()), msg=name)


def test_projection_agrees_with_the_camera_and_an_autograd_jacobian() -> None:
    cam = _camera()
    g = _random_gaussians(5, 4)
    g.means = g.means * 0.1  # well inside the view: the Jacobian clamp is inactive
    view = raster.View.of(cam)
    proj = raster.project(g, view, 0)
    uv, z = cam.project(g.means.numpy())
    np.testing.assert_allclose(proj.means2d.numpy(), uv, atol=1e-4)
    np.testing.assert_allclose(proj.depths.numpy(), z, atol=1e-5)
    cov = G.covariances(g.log_scales, g.quats).double()
    w2c = torch.from_numpy(np.linalg.inv(cam.c2w))

    def pixel(x: torch.Tensor) -> torch.Tensor:  # world point -> (u, v), from Camera's formula
        pc = w2c[:3, :3] @ x + w2c[:3, 3]
        return torch.stack([cam.cx + cam.fx * pc[0] / -pc[2], cam.cy - cam.fy * pc[1] / -pc[2]])

    for i in range(5):
        jac = torch.autograd.functional.jacobian(pixel, g.means[i].double())  # (2, 3) world
        cov2 = jac @ cov[i] @ jac.T + raster.EPS2D * torch.eye(2, dtype=torch.float64)
        conic = torch.linalg.inv(cov2)
        got = proj.conics[i].double()
        np.testing.assert_allclose(
            [got[0], got[1], got[2]], [conic[0, 0], conic[0, 1], conic[1, 1]], rtol=1e-3
        )


def test_sh_degree_zero_is_the_dc_colour_and_higher_bands_depend_on_direction() -> None:
    g = _random_gaussians(4, 5, degree=3)
    d1 = torch.nn.functional.normalize(torch.randn(4, 3, generator=torch.Generator().manual_seed(0)), dim=-1)
    np.testing.assert_allclose(G.eval_sh(0, g.sh, d1).numpy(), (G.SH_C0 * g.sh_dc[:, 0]).numpy())
    assert not torch.allclose(G.eval_sh(3, g.sh, d1), G.eval_sh(3, g.sh, -d1))
    # each band is orthogonal to the constant: averaged over many directions only DC is left
    dirs = torch.nn.functional.normalize(
        torch.randn(200000, 3, generator=torch.Generator().manual_seed(1)), dim=-1
    )
    sh = g.sh[:1].expand(len(dirs), -1, -1)
    np.testing.assert_allclose(
        G.eval_sh(3, sh, dirs).mean(0).numpy(), G.eval_sh(0, sh[:1], dirs[:1])[0].numpy(), atol=1e-2
    )


# ------------------------------------------------------------------------- training
def test_loss_falls_on_a_tiny_capture(sphere_captures: CaptureSet) -> None:
    rep = GaussianSplatsMap(SMOKE.replace(iterations=40, log_every=1))
    rep.build(sphere_captures)
    loss = rep.history.loss
    assert len(loss) == 40 and np.mean(loss[-5:]) < 0.8 * np.mean(loss[:5])
    assert rep.build_info()["status"] == "ok"


def test_same_seed_same_result_and_another_seed_differs(sphere_captures: CaptureSet, tmp_path: Path) -> None:
    files = []
    for k, seed in enumerate((0, 0, 1)):
        rep = GaussianSplatsMap(SMOKE.replace(seed=seed))
        rep.build(sphere_captures)
        files.append(rep.save(tmp_path / f"m{k}.ply").read_bytes())
    assert files[0] == files[1]
    assert files[0] != files[2]


def test_every_profile_is_step_based() -> None:
    """A seconds budget in a profile would make its map depend on the machine's load."""
    for name in GaussianSplatsMap.profiles:
        assert GaussianSplatsMap.profile_params(name).time_budget == 0, name


def test_a_time_budget_stop_is_recorded(sphere_captures: CaptureSet) -> None:
    rep = GaussianSplatsMap(SMOKE.replace(log_every=1))
    rep.build(sphere_captures)
    info = rep.build_info()
    assert (info["steps"], info["iterations"], info["time_limited"]) == (
        SMOKE.iterations,
        SMOKE.iterations,
        False,
    )
    rep = GaussianSplatsMap(SMOKE.replace(log_every=1, time_budget=1e-9))  # reached at the first step
    rep.build(sphere_captures)
    info = rep.build_info()
    assert (info["steps"], info["time_limited"]) == (1, True)


def test_the_same_build_beside_cpu_hogs_gives_the_same_map(
    sphere_captures: CaptureSet, tmp_path: Path
) -> None:
    """The smoke profile built alone and beside two busy-loop processes: the same file, byte for byte."""
    import subprocess
    import sys

    def build(name: str) -> bytes:
        rep = GaussianSplatsMap(SMOKE)
        rep.build(sphere_captures)
        return rep.save(tmp_path / name).read_bytes()

    alone = build("alone.ply")
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        loaded = build("loaded.ply")
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    assert loaded == alone


def test_the_budget_caps_the_initial_draw(sphere_captures: CaptureSet) -> None:
    rep = GaussianSplatsMap(SMOKE.replace(iterations=2, init_points=200, max_gaussians=50))
    rep.build(sphere_captures)
    assert rep.build_info()["gaussians"] <= 50 and rep.history.gaussians[0] == 50


def test_densification_grows_within_the_budget_and_prunes(sphere_captures: CaptureSet) -> None:
    params = SMOKE.replace(iterations=60, init_points=100, max_gaussians=160, log_every=1)
    rep = GaussianSplatsMap(params)
    rep.build(sphere_captures)
    counts = rep.history.gaussians
    assert max(counts) > 100 and max(counts) <= 160
    off = GaussianSplatsMap(params.replace(densify=False))
    off.build(sphere_captures)
    assert set(off.history.gaussians) == {100}


def _adam_after_one_step(g: G.Gaussians) -> tuple[torch.optim.Adam, G.Gaussians]:
    cfg = _cfg()
    g = T.make_params(g)
    opt = T.make_optimizer(g, cfg, 1.0)
    sum(t.sum() for t in g.tensors().values()).backward()
    opt.step()
    return opt, g


def _cfg(**kw: Any) -> T.TrainConfig:
    base = GaussianSplatsMap(SMOKE.replace(**kw))._config("torch", None)
    return base


def test_refine_clones_small_splits_large_and_prunes_transparent() -> None:
    g = _random_gaussians(4, 6, degree=1, opacity_range=(0.5, 0.6))
    g.log_scales = torch.log(torch.tensor([[0.001] * 3, [0.5] * 3, [0.001] * 3, [0.001] * 3]))
    g.opacity_logits[3] = -10.0  # below prune_opacity
    opt, g = _adam_after_one_step(g)
    stats = T.GradStats(torch.tensor([1.0, 1.0, 0.0, 0.0]), torch.ones(4))
    out = T.refine(opt, g, stats, _cfg(), 1.0, False, torch.Generator().manual_seed(0)).detached()
    # kept: 0, 2 (3 pruned, 1 split away); new: 2 children of 1, then a clone of 0
    assert len(out) == 5
    np.testing.assert_array_equal(out.means[0].numpy(), g.means[0].detach().numpy())
    child = (g.log_scales[1].detach() - math.log(1.6)).numpy()
    np.testing.assert_allclose(out.log_scales[2:4].numpy(), np.stack([child, child]), rtol=1e-6)
    assert not np.allclose(out.means[2].numpy(), out.means[3].numpy())  # drawn from the parent
    np.testing.assert_array_equal(out.means[4].numpy(), g.means[0].detach().numpy())
    for group in opt.param_groups:  # Adam's moments follow the rows
        t = group["params"][0]
        assert opt.state[t]["exp_avg"].shape == t.shape
        assert t.requires_grad and t.is_leaf


def test_refine_respects_the_budget() -> None:
    g = _random_gaussians(4, 7, degree=0, opacity_range=(0.5, 0.6))
    g.log_scales = torch.full((4, 3), math.log(0.001))
    opt, g = _adam_after_one_step(g)
    stats = T.GradStats(torch.tensor([1.0, 3.0, 2.0, 0.0]), torch.ones(4))
    cfg = _cfg(max_gaussians=6)
    out = T.refine(opt, g, stats, cfg, 1.0, False, torch.Generator().manual_seed(0)).detached()
    assert len(out) == 6  # the two strongest gradients (1, 2) were cloned
    np.testing.assert_array_equal(out.means[4:].numpy(), g.means[[1, 2]].detach().numpy())


def test_training_reports_progress(sphere_captures: CaptureSet) -> None:
    calls: list[tuple[int, int, dict[str, Any]]] = []
    previous = progress.set_sink(lambda done, total, info: calls.append((done, total, info)))
    try:
        GaussianSplatsMap(SMOKE.replace(iterations=8)).build(sphere_captures)
    finally:
        progress.set_sink(previous)
    assert calls and calls[0][0] == 1 and calls[-1][:2] == (8, 8)
    assert all(set(info) == {"loss", "gaussians"} for _, _, info in calls)


# ------------------------------------------------------------------------- health
def test_a_map_that_renders_only_background_is_collapsed(sphere_captures: CaptureSet) -> None:
    rep = GaussianSplatsMap(SMOKE.replace(iterations=1, init_opacity=1e-4, densify=False))
    rep.build(sphere_captures)
    info = rep.build_info()
    assert info["status"] == "collapsed"
    assert info["train_psnr"] == pytest.approx(info["baselines"]["background"])


def test_a_non_finite_loss_is_diverged(sphere_captures: CaptureSet, monkeypatch: pytest.MonkeyPatch) -> None:
    real = T.photometric_loss
    monkeypatch.setattr(T, "photometric_loss", lambda p, t, lam: real(p, t, lam) * math.nan)
    rep = GaussianSplatsMap(SMOKE.replace(iterations=10))
    rep.build(sphere_captures)
    assert rep.build_info()["status"] == "diverged"
    assert rep.build_info()["steps"] == 1


def test_non_finite_parameters_are_diverged(
    sphere_captures: CaptureSet, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = T.train

    def poisoned(*args: Any, **kw: Any) -> Any:
        g, hist = real(*args, **kw)
        g.means[0, 0] = math.inf
        return g, hist

    monkeypatch.setattr(T, "train", poisoned)
    rep = GaussianSplatsMap(SMOKE.replace(iterations=2))
    rep.build(sphere_captures)
    assert rep.build_info()["status"] == "diverged"


# ------------------------------------------------------------------------- params
def test_cross_field_params_name_the_field() -> None:
    with pytest.raises(ParamError, match="lr_means_final"):
        GaussianSplatsMap.Params(lr_means=1e-4, lr_means_final=1e-3)
    with pytest.raises(ParamError, match="sh_degree"):
        GaussianSplatsMap.Params(sh_degree=4)


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the CPU refusal")
def test_gsplat_backend_without_cuda_is_a_param_error(sphere_captures: CaptureSet) -> None:
    with pytest.raises(ParamError, match="backend"):
        GaussianSplatsMap(SMOKE.replace(backend="gsplat", device="cpu")).build(sphere_captures)


# ------------------------------------------------------------------------- files
def _map(degree: int = 2, n: int = 30) -> GaussianSplatsMap:
    rep = GaussianSplatsMap(SMOKE.replace(sh_degree=degree))
    rep.gaussians = _random_gaussians(n, 8, degree=degree)
    rep.background = np.array([0.25, 0.5, 0.75], np.float32)
    return rep


def test_ply_has_the_inria_layout(tmp_path: Path) -> None:
    import plyfile

    rep = _map(degree=2)
    assert rep.gaussians is not None
    path = rep.save(tmp_path / "m.ply")
    v = plyfile.PlyData.read(str(path))["vertex"]
    names = [p.name for p in v.properties]
    assert names == ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"] + [
        f"f_rest_{i}" for i in range(24)
    ] + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    assert all(p.val_dtype in ("f4", "float32", "float") for p in v.properties)
    g = rep.gaussians
    # f_rest is channel-major: red's 8 higher-band coefficients, then green's, then blue's
    np.testing.assert_array_equal(v["f_rest_9"], g.sh_rest[:, 1, 1].numpy())  # green, band 2
    np.testing.assert_array_equal(v["f_rest_16"], g.sh_rest[:, 0, 2].numpy())  # blue, band 1
    np.testing.assert_array_equal(v["rot_0"], g.quats[:, 0].numpy())
    np.testing.assert_array_equal(v["opacity"], g.opacity_logits.numpy())
    assert rep.size() == path.stat().st_size


@pytest.mark.parametrize("degree", [0, 1, 3])
def test_save_load_identical_tensors_and_renders(degree: int, tmp_path: Path) -> None:
    rep = _map(degree=degree)
    loaded = GaussianSplatsMap.load(rep.save(tmp_path / "m.ply"))
    assert loaded.gaussians is not None and rep.gaussians is not None
    for k, t in rep.gaussians.tensors().items():
        np.testing.assert_array_equal(loaded.gaussians.tensors()[k].numpy(), t.numpy(), err_msg=k)
    np.testing.assert_array_equal(loaded.background, rep.background)
    assert loaded.params == rep.params
    cam = _camera()
    a, b = rep.render(cam), loaded.render(cam)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(np.isnan(a[1]), np.isnan(b[1]))


def test_a_foreign_3dgs_ply_loads_with_defaults(tmp_path: Path) -> None:
    from repbench.plugins import _ply

    rep = _map(degree=1)
    assert rep.gaussians is not None
    path = _ply.write_ply(tmp_path / "inria.ply", [("vertex", ply.vertex_array(rep.gaussians))])
    loaded = GaussianSplatsMap.load(path)
    assert isinstance(loaded.params, GaussianSplatsMap.Params)
    assert loaded.params.sh_degree == 1 and (loaded.background == 1).all()
    assert loaded.gaussians is not None and len(loaded.gaussians) == 30


def _header(n: int, props: list[str], comments: tuple[str, ...] = ()) -> bytes:
    lines = [
        "ply",
        "format binary_little_endian 1.0",
        *[f"comment {c}" for c in comments],
        f"element vertex {n}",
    ]
    lines += [f"property float {p}" for p in props] + ["end_header", ""]
    return "\n".join(lines).encode()


def _one_camera(**edit: Any) -> str:
    """A cameras comment of one camera, its fields edited."""
    import json

    return "cameras " + json.dumps([{**_camera().to_dict(), **edit}])


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (_header(10**12, ply.property_names(0)) + b"\0" * 56, "declares"),
        (_header(1, ply.property_names(0)[:-1]) + b"\0" * 64, "rot_3"),
        (_header(1, [*ply.property_names(0), "f_rest_0"]) + b"\0" * 72, "no SH degree"),
        (_header(1, ply.property_names(0)) + np.full(17, np.nan, "<f4").tobytes(), "NaN"),
        (_header(1, ply.property_names(0)) + np.zeros(17, "<f4").tobytes(), "quaternion"),
        (
            _header(1, ply.property_names(0), ('params {"iterations": -1}',)) + np.ones(17, "<f4").tobytes(),
            "iterations",
        ),
        (
            _header(1, ply.property_names(0), ('params {"sh_degree": 2}',)) + np.ones(17, "<f4").tobytes(),
            "sh_degree",
        ),
        (_header(1, ply.property_names(0), ("params [1",)) + np.ones(17, "<f4").tobytes(), "params"),
        (_header(1, ply.property_names(0), ("cameras [1",)) + np.ones(17, "<f4").tobytes(), "cameras"),
        (_header(1, ply.property_names(0), ("cameras {}",)) + np.ones(17, "<f4").tobytes(), "JSON array"),
        (
            _header(1, ply.property_names(0), ('cameras [{"fx": 1}]',)) + np.ones(17, "<f4").tobytes(),
            "camera",
        ),
        (
            _header(1, ply.property_names(0), ("cameras [" + ",".join(["{}"] * 65) + "]",))
            + np.ones(17, "<f4").tobytes(),
            "at most 64",
        ),
        (
            _header(1, ply.property_names(0), (_one_camera(width=10**6),)) + np.ones(17, "<f4").tobytes(),
            "pixels a side",
        ),
        (b"not a ply at all\x00\x01", "not a PLY"),
    ],
)
def test_hostile_ply_is_refused(data: bytes, match: str, tmp_path: Path) -> None:
    path = tmp_path / "bad.ply"
    path.write_bytes(data)
    with pytest.raises(InputError, match=match):
        GaussianSplatsMap.load(path)


# ------------------------------------------------------------------------- query
def test_density_is_the_opacity_weighted_sum_within_three_sigma() -> None:
    g = _random_gaussians(50, 9, degree=0)
    grid = G.build_density_grid(g)
    pts = np.random.default_rng(0).uniform(-0.5, 0.5, (3000, 3))
    pts[0] = g.means[0].numpy()
    got = G.density(grid, pts)
    # brute force over every Gaussian
    means = g.means.double().numpy()
    prec = np.linalg.inv(G.covariances(g.log_scales.double(), g.quats.double()).numpy())
    opa = torch.sigmoid(g.opacity_logits.double()).numpy()
    d = pts[:, None] - means[None]
    maha = np.einsum("qni,nij,qnj->qn", d, prec, d)
    want = (np.where(maha <= 9, opa * np.exp(-0.5 * maha), 0)).sum(1)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    assert got[0] >= opa[0]
    assert G.density(grid, np.array([[100.0, 0, 0]]))[0] == 0


def test_surface_points_are_the_rendered_depth_of_the_stored_cameras(tmp_path: Path) -> None:
    rep = _map(degree=0, n=40)
    assert rep.gaussians is not None
    with torch.no_grad():
        rep.gaussians.opacity_logits.fill_(4.0)  # opaque: most pixels reach opacity 0.5
    cams = [
        _camera(),
        Camera.from_fov(
            40.0, 16, 12, look_at(np.array([2.5, 0.3, 1.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
        ),
    ]
    rep.cameras = cams
    pts = rep.surface_points(300)
    rendered = np.concatenate([c.unproject(rep.render(c)[1])[0] for c in cams]).astype(np.float32)
    assert len(rendered) > 50
    assert {tuple(p) for p in pts} <= {tuple(p) for p in rendered}
    assert {tuple(p) for p in pts}.isdisjoint({tuple(c) for c in rep.gaussians.means.numpy()})
    # the cameras travel with the file, so a loaded map gives the same points
    loaded = GaussianSplatsMap.load(rep.save(tmp_path / "m.ply"))
    assert [c.to_dict() for c in loaded.cameras] == [c.to_dict() for c in cams]
    np.testing.assert_array_equal(loaded.surface_points(300), pts)
    assert rep.size() == (tmp_path / "m.ply").stat().st_size


def test_build_keeps_spread_train_cameras(sphere_captures: CaptureSet) -> None:
    from repbench.plugins.gaussian_splats.plugin import SURFACE_CAMERAS, spread_cameras

    rep = GaussianSplatsMap(SMOKE.replace(iterations=2))
    rep.build(sphere_captures)
    train = sphere_captures.train_set().cameras
    assert len(rep.cameras) == min(SURFACE_CAMERAS, len(train))
    assert rep.cameras[0] is train[0] and rep.cameras[-1] is train[-1]
    assert spread_cameras(train, 100) == train and spread_cameras([], 8) == []


def test_build_needs_no_masks(sphere_captures: CaptureSet) -> None:
    # all-True masks (same targets, same depth): the same Gaussians, so the masks are read
    # only as the photometric targets (the initial points are all finite depth in the bounds)
    a, b = GaussianSplatsMap(SMOKE), GaussianSplatsMap(SMOKE)
    a.build(sphere_captures)
    b.build(without_masks(sphere_captures))
    assert a.gaussians is not None and b.gaussians is not None
    for k, t in a.gaussians.tensors().items():
        np.testing.assert_array_equal(b.gaussians.tensors()[k].numpy(), t.numpy(), err_msg=k)
    assert a.build_info()["masks"] == "none"


def test_depth_points_are_all_finite_depth_inside_the_bounds(sphere_captures: CaptureSet) -> None:
    import dataclasses

    train = sphere_captures.train_set()
    masked = np.concatenate(
        [c.unproject(np.where(train.mask[i], train.depth[i], np.nan))[0] for i, c in enumerate(train.cameras)]
    )
    pts, cols = G.depth_points(dataclasses.replace(train, mask=np.zeros_like(train.mask)))
    np.testing.assert_array_equal(pts, masked)  # no mask needed: depth is NaN off the sphere
    assert len(cols) == len(pts)
    # a wall far behind the object (depth everywhere) adds no point outside the bounds
    far = np.where(np.isfinite(train.depth), train.depth, np.float32(50.0))
    pts2, _ = G.depth_points(dataclasses.replace(train, depth=far))
    np.testing.assert_array_equal(pts2, masked)


def test_query_is_clipped_density_and_surface_points_are_visible_centres() -> None:
    from repbench.plugins.gaussian_splats.plugin import SURFACE_MIN_OPACITY

    rep = _map(degree=0, n=20)
    assert rep.gaussians is not None
    g = rep.gaussians
    occ = rep.query(g.means.double().numpy())
    assert occ.dtype == np.float32 and (occ <= 1).all()
    # make half the Gaussians near-transparent: they must never be drawn
    with torch.no_grad():
        g.opacity_logits[::2] = -10.0
    seen = torch.sigmoid(g.opacity_logits).numpy() >= SURFACE_MIN_OPACITY
    assert 0 < seen.sum() < len(seen)
    assert rep.cameras == []  # no camera (a foreign 3DGS file): the centres
    pts = rep.surface_points(200)
    centres = {tuple(c) for c in g.means.numpy()[seen]}
    assert all(tuple(p) in centres for p in pts)


# ------------------------------------------------------------------------- CUDA
@pytest.mark.gpu
def test_gsplat_cuda_agrees_with_the_torch_rasterizer() -> None:
    pytest.importorskip("gsplat")
    cam = _camera(64, 48)
    g = _random_gaussians(200, 10, degree=2)
    gc = G.Gaussians(**{k: v.cuda() for k, v in g.tensors().items()})
    bg = torch.tensor([0.2, 0.5, 1.0], device="cuda")
    view = raster.View.of(cam, "cuda")
    a = raster.render_gsplat(gc, view, 2, bg)
    b = raster.render(gc, view, 2, bg)
    np.testing.assert_allclose(a.rgb.cpu().numpy(), b.rgb.cpu().numpy(), atol=2e-3)
    np.testing.assert_allclose(a.alpha.cpu().numpy(), b.alpha.cpu().numpy(), atol=2e-3)


@pytest.mark.gpu
def test_cuda_build_gives_depth_rendered_surface_points(sphere_captures: CaptureSet) -> None:
    rep = GaussianSplatsMap(SMOKE.replace(device="cuda", backend="torch"))
    rep.build(sphere_captures)
    assert rep.cameras and rep.build_info()["masks"] == "none"
    pts = rep.surface_points(100)
    assert pts.shape == (100, 3) and np.isfinite(pts).all()
