"""hash_nerf: the encoding against its reference, training, determinism, files, health."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from maskless import without_masks
from neural_files import first_camera_width, rewrite, set_json

from repbench.core import progress
from repbench.core.captures import CaptureSet
from repbench.core.conformance import ConformanceSuite
from repbench.core.errors import InputError, ParamError
from repbench.core.representation import RateDistortion
from repbench.plugins import _neural as N
from repbench.plugins.hash_nerf.encoding import GridSpec, HashEncoding, reference_encode
from repbench.plugins.hash_nerf.field import HashField
from repbench.plugins.hash_nerf.hull import mask_hull
from repbench.plugins.hash_nerf.plugin import HashNeRFMap, HashNeRFParams


class TestHashNeRFConformance(ConformanceSuite):
    representation = HashNeRFMap


def _params(**kw: Any) -> HashNeRFParams:
    base = HashNeRFMap.profile_params("smoke")
    assert isinstance(base, HashNeRFParams)
    return base.replace(log_every=1, **kw)


def _build(captures: CaptureSet, **kw: Any) -> HashNeRFMap:
    rep = HashNeRFMap(_params(**kw))
    rep.build(captures)
    return rep


@pytest.fixture(scope="module")
def built(sphere_captures: CaptureSet) -> HashNeRFMap:
    return _build(sphere_captures)


# ------------------------------------------------------------------ encoding
@pytest.mark.parametrize(
    "spec",
    [
        GridSpec(8, 4, 17, 16, 256),
        GridSpec(4, 2, 12, 4, 32),
        GridSpec(3, 1, 8, 2, 64),
        GridSpec(1, 2, 8, 2, 2),
    ],
)
def test_encoding_matches_reference(spec: GridSpec) -> None:
    torch.manual_seed(0)
    enc = HashEncoding(spec)
    torch.nn.init.uniform_(enc.table, -1, 1)
    x = torch.rand(400, 3)
    x[0], x[1], x[2] = 0.0, 1.0, torch.tensor([0.0, 1.0, 0.5])  # the cube's corners and faces
    torch.testing.assert_close(enc(x), reference_encode(spec, enc.table.detach(), x), atol=1e-5, rtol=0)


@pytest.mark.parametrize("spec", [GridSpec(8, 4, 12, 4, 64), GridSpec(3, 1, 8, 2, 64)])
def test_encoding_gradient_matches_reference(spec: GridSpec) -> None:
    # the fused gather's own backward (scatter of w * grad) against autograd through the
    # plain per-level, per-corner reference, with repeated rows (many points, small tables)
    torch.manual_seed(0)
    enc = HashEncoding(spec)
    x = torch.rand(300, 3)
    r = torch.randn(300, spec.out_dim)
    (enc(x) * r).sum().backward()
    fast = enc.table.grad
    assert fast is not None
    table = enc.table.detach().clone().requires_grad_(True)
    (reference_encode(spec, table, x) * r).sum().backward()
    assert table.grad is not None and bool((table.grad != 0).any())
    torch.testing.assert_close(fast, table.grad, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize(
    "spec", [GridSpec(8, 4, 17, 16, 143), GridSpec(3, 1, 8, 2, 64), GridSpec(2, 2, 22, 8, 2048)]
)
def test_corner_indices_are_the_plain_rows_and_weights(spec: GridSpec) -> None:
    # exactly (not within a tolerance) the rows and float32 weights written corner by corner:
    # the fast path's layout must not change a single bit of what training sees
    from repbench.plugins.hash_nerf.encoding import PRIMES

    torch.manual_seed(0)
    enc = HashEncoding(spec)
    x = torch.rand(500, 3)
    x[0], x[1], x[2] = 0.0, 1.0, torch.tensor([1.5, -0.5, 0.5])  # corners, and outside the cube
    idx, w = enc.corner_indices(x)
    offset = 0
    for level, (res, size, dense) in enumerate(
        zip(spec.resolutions(), spec.level_sizes(), spec.dense(), strict=True)
    ):
        pos = x.clamp(0, 1) * res
        i0 = pos.floor().clamp(0, res - 1)
        frac = pos - i0
        for c in range(8):
            b = [(c >> k) & 1 for k in range(3)]
            corner = [i0[:, k].long() + b[k] for k in range(3)]
            if dense:
                row = corner[0] + (res + 1) * (corner[1] + (res + 1) * corner[2])
            else:
                row = (corner[0] * PRIMES[0]) ^ (corner[1] * PRIMES[1]) ^ (corner[2] * PRIMES[2])
                row = row % (1 << spec.log2_table)
            wk = [frac[:, k] if b[k] else 1 - frac[:, k] for k in range(3)]
            assert torch.equal(idx[:, level, c].long(), offset + row), (level, c)
            assert torch.equal(w[:, level, c], wk[0] * wk[1] * wk[2]), (level, c)
        offset += size


def test_optimizer_is_fused_adam_with_instant_ngp_settings(monkeypatch: pytest.MonkeyPatch) -> None:
    from repbench.plugins.hash_nerf import train as T

    cfg = T.TrainConfig(lr=0.1, seed=0, iterations=1, rays_per_batch=1, bf16=False, weight_decay=0.5)
    model = HashField(GridSpec(2, 2, 8, 2, 4))
    opt = T.optimizer(model, cfg)
    assert opt.defaults["fused"] and opt.defaults["eps"] == 1e-15 and opt.defaults["betas"] == (0.9, 0.99)
    assert [g["weight_decay"] for g in opt.param_groups] == [0.0, 0.5]  # no decay on the table
    real = torch.optim.Adam

    def no_fused(*args: Any, **kw: Any) -> torch.optim.Adam:
        if kw.get("fused"):
            raise RuntimeError("`fused=True` requires all the params to be CUDA tensors")  # torch < 2.4
        return real(*args, **kw)

    monkeypatch.setattr(torch.optim, "Adam", no_fused)
    old = T.optimizer(model, cfg)
    assert old.defaults["foreach"] and not old.defaults["fused"] and old.defaults["eps"] == 1e-15


def test_spec_levels_dense_then_hashed() -> None:
    spec = GridSpec(8, 4, 17, 16, 256)
    res = spec.resolutions()
    assert res[0] == 16 and res[-1] == 256 and res == sorted(res)
    assert spec.dense() == [(r + 1) ** 3 <= 1 << 17 for r in res]
    assert spec.level_sizes()[-1] == 1 << 17 and spec.num_entries == sum(spec.level_sizes())


def test_hash_collides_only_on_hashed_levels() -> None:
    # every corner of a dense level has its own row: distinct corners give distinct rows
    spec = GridSpec(1, 1, 12, 8, 8)
    enc = HashEncoding(spec)
    g = torch.stack(torch.meshgrid(*[torch.arange(9.0) / 8] * 3, indexing="ij"), -1).reshape(-1, 3)
    idx, w = enc.corner_indices(g)
    rows = {int(i) for i, wt in zip(idx.reshape(-1), w.reshape(-1), strict=True) if wt > 0.5}
    assert len(rows) == 9**3 and max(rows) < spec.num_entries
    torch.testing.assert_close(w.sum(-1), torch.ones(len(g), 1))


def test_field_outputs_activated() -> None:
    rgb, sigma = HashField(GridSpec(4, 2, 12, 4, 32), 2.0)(torch.rand(50, 3))
    assert rgb.shape == (50, 3) and ((rgb > 0) & (rgb < 1)).all() and (sigma > 0).all()


# ------------------------------------------------------------------ params
@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("levels", 0),
        ("levels", 33),
        ("features", 3),
        ("log2_table", 23),
        ("lr", 0.0),
        ("iterations", 0),
        ("rays_per_batch", 0),
        ("occ_resolution", 2),
        ("early_stop", 1.0),
    ],
)
def test_bad_params_name_the_field(field: str, value: object) -> None:
    with pytest.raises(ParamError, match=field):
        HashNeRFParams(**{field: value})


def test_cross_field_checks() -> None:
    with pytest.raises(ParamError, match="finest_resolution"):
        HashNeRFParams(base_resolution=64, finest_resolution=32)
    with pytest.raises(ParamError, match="far"):
        HashNeRFParams(near=3.0, far=2.0)
    with pytest.raises(ParamError, match="log2_table"):
        HashNeRFParams.from_strings({"log2_table": "big"})


def test_profiles() -> None:
    for name in ("smoke", "quick", "paper"):
        assert isinstance(HashNeRFMap.profile_params(name), HashNeRFParams)
    with pytest.raises(InputError):
        HashNeRFMap.profile_params("nope")
    assert HashNeRFMap.rate_distortion == RateDistortion("log2_table", (13, 15, 17, 19))


# ------------------------------------------------------------------ training
def test_loss_falls(sphere_captures: CaptureSet) -> None:
    rep = _build(sphere_captures, iterations=40)
    loss = rep.history.loss
    assert len(loss) == 40 and all(math.isfinite(x) for x in loss)
    assert np.mean(loss[-5:]) < 0.5 * np.mean(loss[:3])
    assert rep.history.status == "ok"


def test_same_seed_same_result(sphere_captures: CaptureSet) -> None:
    a, b, c = (
        _build(sphere_captures, seed=3),
        _build(sphere_captures, seed=3),
        _build(sphere_captures, seed=4),
    )
    assert a.field is not None and b.field is not None and c.field is not None
    for (k, va), vb in zip(a.field.state_dict().items(), b.field.state_dict().values(), strict=True):
        assert torch.equal(va, vb), k
    assert a.history.loss == b.history.loss
    assert not torch.equal(a.field.encoding.table, c.field.encoding.table)


def test_occupancy_grid_empties_space(sphere_captures: CaptureSet) -> None:
    # no masks are used: the grid learns from the field that most of the box is empty
    rep = _build(sphere_captures, iterations=60)
    assert rep.occupied_fraction() < 0.9
    assert rep.scene is not None
    centre = rep.scene.lo + (rep.scene.hi - rep.scene.lo) / 2
    assert bool(rep.scene.grid.lookup(centre[None])[0]), "the sphere's centre stays occupied"


def test_hull_lever_restricts_the_grid(sphere_captures: CaptureSet) -> None:
    lo, hi = sphere_captures.bounds
    hull = mask_hull(sphere_captures.train_set(), lo, hi, 16)  # what build sees
    assert hull.mean() < 0.8 and hull[8, 8, 8]
    rep = _build(sphere_captures, iterations=4, hull=True)
    assert rep.scene is not None
    bits = rep.scene.grid.bits.cpu().numpy()
    assert not (bits & ~hull).any()


def test_progress_reports(sphere_captures: CaptureSet) -> None:
    calls: list[tuple[int, int, dict[str, Any]]] = []
    previous = progress.set_sink(lambda done, total, info: calls.append((done, total, info)))
    try:
        _build(sphere_captures, iterations=6)
    finally:
        progress.set_sink(previous)
    assert calls[0][0] == 1 and calls[-1][:2] == (6, 6)
    assert all(set(info) == {"loss", "psnr"} for _, _, info in calls)


# ------------------------------------------------------------------ health
def test_forced_collapse_is_detected(built: HashNeRFMap, sphere_captures: CaptureSet) -> None:
    assert built.field is not None
    state = {k: v.clone() for k, v in built.field.state_dict().items()}
    try:
        with torch.no_grad():  # no density anywhere: every view shows only the background
            last = built.field.density_mlp[-1]
            last.weight.zero_()
            last.bias.fill_(-60.0)
        test = [int(i) for i in sphere_captures.test]
        preds = np.stack([built.render(sphere_captures.cameras[i])[0] for i in test])
        targets = np.stack([sphere_captures.target_rgb(i) for i in test])
        status, _, _ = N.health(preds, targets, sphere_captures.background, built.history.loss)
        assert status == "collapsed"
    finally:
        built.field.load_state_dict(state)


def test_forced_nan_is_diverged(sphere_captures: CaptureSet, monkeypatch: pytest.MonkeyPatch) -> None:
    def nan_init(self: HashEncoding) -> None:
        torch.nn.init.constant_(self.table, math.nan)

    monkeypatch.setattr(HashEncoding, "reset_parameters", nan_init)
    rep = _build(sphere_captures, iterations=10, occ_warmup=0)
    assert rep.history.status == "diverged" and rep.build_info()["status"] == "diverged"
    assert len(rep.history.loss) == 1 and math.isnan(rep.history.loss[0])


def test_health_rules() -> None:
    base = {"background": 10.0, "mean": 11.0}
    assert N.classify_run(11.04, base, [0.1]) == "collapsed"
    assert N.classify_run(20.0, base, [0.1, 0.05]) == "ok"
    assert N.classify_run(20.0, base, [0.1, math.inf]) == "diverged"


def test_build_info(built: HashNeRFMap) -> None:
    info = built.build_info()
    assert info["status"] == built.history.status and info["steps"] == built.params.iterations
    assert info["final_loss"] == built.history.loss[-1] and set(info["baselines"]) == {"background", "mean"}
    assert 0 < info["occupied_fraction"] <= 1 and info["samples_last_step"] > 0
    assert info["masks"] == "none" and info["finest_resolution"] == built.params.finest_resolution
    json.dumps(info)


def test_build_needs_no_masks(sphere_captures: CaptureSet) -> None:
    # all-True masks (same targets): the same map, so the masks are read only as targets
    a = _build(sphere_captures, iterations=12)
    b = _build(without_masks(sphere_captures), iterations=12)
    assert a.history.loss == b.history.loss
    cam = sphere_captures.cameras[0]
    np.testing.assert_array_equal(a.render(cam)[0], b.render(cam)[0])
    # the hull lever does read them, and says so
    hull = _build(sphere_captures, iterations=2, hull=True)
    assert hull.build_info()["masks"] == "hull"


def test_auto_finest_resolution_follows_the_pixel_footprint() -> None:
    from repbench.core.analytic import analytic_captures
    from repbench.plugins.hash_nerf.plugin import AUTO_FINEST_MAX, auto_finest_resolution

    # scale-free: a 2 cm sphere seen from 12 cm gets the grid of a 0.5 m one seen from 3 m
    big = analytic_captures(size=0.5, radius=3.0, width=64, height=64)
    small = analytic_captures(size=0.02, radius=0.12, width=64, height=64)
    a = auto_finest_resolution(big.train_set(), 16)
    assert a == auto_finest_resolution(small.train_set(), 16)
    # two cells per pixel: bounds side / (distance / fy) * 2, from the cameras' own numbers
    cam = big.cameras[0]
    side = float((big.bounds[1] - big.bounds[0]).max())
    assert a == round(2 * side / (3.0 / cam.fy))
    # twice the pixels, twice the cells; clamped to [base, AUTO_FINEST_MAX]
    wide = analytic_captures(size=0.5, radius=3.0, width=128, height=128)
    assert auto_finest_resolution(wide.train_set(), 16) == round(2 * side / (3.0 / wide.cameras[0].fy))
    assert auto_finest_resolution(big.train_set(), 4 * a) == 4 * a
    far = analytic_captures(size=0.5, radius=3.0, width=64, height=64, fov_deg=0.2)
    assert auto_finest_resolution(far.train_set(), 16) == AUTO_FINEST_MAX


def test_build_resolves_the_auto_resolution(sphere_captures: CaptureSet, tmp_path: Path) -> None:
    from repbench.plugins.hash_nerf.plugin import auto_finest_resolution

    rep = _build(sphere_captures, iterations=2, finest_resolution=0, base_resolution=4)
    want = auto_finest_resolution(sphere_captures.train_set(), 4)
    assert rep.params.finest_resolution == want and rep.build_info()["finest_resolution"] == want
    loaded = HashNeRFMap.load(rep.save(tmp_path / "m.safetensors"))
    assert loaded.params.finest_resolution == want
    with pytest.raises(ParamError, match="finest_resolution"):
        HashNeRFParams().spec()
    assert _build(sphere_captures, iterations=2).params.finest_resolution == 32  # explicit: kept


def test_render_oversample_marches_finer(built: HashNeRFMap, sphere_captures: CaptureSet) -> None:
    from repbench.plugins.hash_nerf.render import render_camera

    field, scene = built._ready()
    cam = sphere_captures.cameras[0]
    coarse = render_camera(field, scene, cam, False, oversample=1)[0]
    fine = render_camera(field, scene, cam, False, oversample=2)[0]
    assert built.params.render_oversample == 2
    np.testing.assert_array_equal(built.render(cam)[0], fine)
    assert not np.array_equal(coarse, fine)
    # the finer midpoints lie between the coarse ones: the same field, a closer quadrature
    assert float(np.abs(coarse - fine).mean()) < 0.05
    assert scene.finer(2).step == scene.step / 2 and scene.finer(2).max_samples == 2 * scene.max_samples


# ------------------------------------------------------------------ files
def test_save_load_identical(built: HashNeRFMap, sphere_captures: CaptureSet, tmp_path: Path) -> None:
    path = built.save(tmp_path / "m.safetensors")
    loaded = HashNeRFMap.load(path)
    lo, hi = sphere_captures.bounds
    pts = np.random.default_rng(0).uniform(lo, hi, size=(500, 3))
    np.testing.assert_array_equal(loaded.query(pts), built.query(pts))
    cam = sphere_captures.cameras[int(sphere_captures.test[0])]
    for x, y in zip(loaded.render(cam), built.render(cam), strict=True):
        np.testing.assert_array_equal(np.nan_to_num(x, nan=-1), np.nan_to_num(y, nan=-1))
    np.testing.assert_array_equal(loaded.surface_points(50), built.surface_points(50))
    assert loaded.history.loss == built.history.loss


@pytest.mark.parametrize("fp16", [True, False])
def test_table_dtype_sets_the_size(sphere_captures: CaptureSet, tmp_path: Path, fp16: bool) -> None:
    from safetensors import safe_open

    rep = _build(sphere_captures, iterations=2, fp16_tables=fp16)
    path = rep.save(tmp_path / "m.safetensors")
    with safe_open(str(path), framework="pt") as f:
        assert f.get_slice("encoding.table").get_dtype() == ("F16" if fp16 else "F32")
    loaded = HashNeRFMap.load(path)
    cam = sphere_captures.cameras[0]
    np.testing.assert_array_equal(loaded.render(cam)[0], rep.render(cam)[0])


def test_query_outside_bounds_is_free(built: HashNeRFMap, sphere_captures: CaptureSet) -> None:
    far = sphere_captures.bounds[1] + 5.0
    assert built.query(far[None]).tolist() == [0.0]


# ------------------------------------------------------------------ hostile files
@pytest.fixture(scope="module")
def saved(built: HashNeRFMap, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return built.save(tmp_path_factory.mktemp("hash") / "map.safetensors")


@pytest.mark.parametrize(
    ("meta_edit", "tensor_edit", "match"),
    [
        (set_json("params", "log2_table", 40), None, "log2_table"),
        (set_json("params", "levels", 10**6), None, "levels"),
        (set_json("params", "occ_resolution", 10**5), None, "occ_resolution"),
        (set_json("params", "log2_table", 20), None, "do not match the params"),
        (set_json("params", "fp16_tables", False), None, "do not match the params"),
        (set_json("params", "finest_resolution", 0), None, "finest_resolution"),
        (set_json("scene", "step", -1.0), None, "step"),
        (set_json("scene", "lo", [0, 0, "x"]), None, "hash_nerf|lo"),
        (first_camera_width, None, "100000"),
        (lambda m: m.update(format="other"), None, "not a hash_nerf file"),
        (None, lambda t: t.pop("occupancy_bits"), "do not match the params"),
        (
            None,
            lambda t: t.update({"encoding.table": torch.zeros(10, 2, dtype=torch.float16)}),
            "do not match",
        ),
    ],
)
def test_hostile_files_refused(
    saved: Path, tmp_path: Path, meta_edit: Any, tensor_edit: Any, match: str
) -> None:
    bad = rewrite(saved, tmp_path / "bad.safetensors", meta_edit, tensor_edit)
    with pytest.raises(InputError, match=match) as err:
        HashNeRFMap.load(bad)
    assert "bad.safetensors" in str(err.value)


def test_declared_sizes_checked_before_reading(
    saved: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # a file declaring the largest table the params allow is refused from its header alone
    from safetensors import safe_open

    bad = rewrite(saved, tmp_path / "big.safetensors", set_json("params", "log2_table", 22))
    reads: list[str] = []
    real = safe_open

    class Spy:
        def __init__(self, *a: Any, **k: Any) -> None:
            self._f = real(*a, **k)

        def __enter__(self) -> Any:
            f = self._f.__enter__()

            class Wrapped:
                def __getattr__(self, name: str) -> Any:
                    if name == "get_tensor":

                        def get_tensor(key: str) -> Any:
                            reads.append(key)
                            return f.get_tensor(key)

                        return get_tensor
                    return getattr(f, name)

            return Wrapped()

        def __exit__(self, *exc: Any) -> Any:
            return self._f.__exit__(*exc)

    monkeypatch.setattr("safetensors.safe_open", Spy)
    with pytest.raises(InputError, match="do not match"):
        HashNeRFMap.load(bad)
    assert reads == []


def test_untouched_rewrite_loads(saved: Path, tmp_path: Path) -> None:
    same = rewrite(saved, tmp_path / "same.safetensors")
    assert HashNeRFMap.load(same).params == HashNeRFMap.load(saved).params


def test_bf16_metadata_is_json(saved: Path, tmp_path: Path) -> None:
    """The "bf16" entry is JSON like its siblings; the "True" / "False" of earlier files still read."""
    from safetensors import safe_open

    with safe_open(str(saved), framework="pt") as f:
        assert json.loads(f.metadata()["bf16"]) in (True, False)
    for old, want in (("True", True), ("False", False)):
        path = rewrite(saved, tmp_path / f"{old}.safetensors", lambda m, v=old: m.update(bf16=v))
        assert HashNeRFMap.load(path).bf16 is want


@pytest.mark.gpu
def test_cuda_build_and_render(sphere_captures: CaptureSet) -> None:
    rep = _build(sphere_captures, iterations=10, device="cuda")
    assert rep.scene is not None and rep.scene.lo.device.type == "cuda"
    rgb, _depth = rep.render(sphere_captures.cameras[0])
    assert rgb.shape == (32, 32, 3) and np.isfinite(rgb).all()


@pytest.mark.gpu
def test_cuda_gather_matches_the_cpu() -> None:
    # the fused gather's forward and own backward on CUDA give the CPU's values
    spec = GridSpec(8, 4, 12, 4, 64)
    torch.manual_seed(0)
    enc = HashEncoding(spec)
    x, r = torch.rand(300, 3), torch.randn(300, spec.out_dim)
    out_cpu = enc(x)
    (out_cpu * r).sum().backward()
    assert enc.table.grad is not None
    grad_cpu = enc.table.grad.clone()
    enc = enc.cuda()
    enc.table.grad = None
    out = enc(x.cuda())
    (out * r.cuda()).sum().backward()
    assert enc.table.grad is not None
    torch.testing.assert_close(out.detach().cpu(), out_cpu.detach(), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(enc.table.grad.cpu(), grad_cpu, atol=1e-5, rtol=1e-5)
