"""Every registered plugin, built-in or third-party, runs the conformance suite; and what the suite
says to a plugin that makes one of a plugin author's usual mistakes."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from _mistake_plugins import (
    BadDefault,
    BareLoad,
    Float64Render,
    GoodBall,
    SidecarSave,
    SwappedRender,
    Uint8Render,
    UnboundedParam,
)

from repbench.core.conformance import TINY_SIZE, ConformanceSuite, save_alone, tiny_captures
from repbench.core.outputs import PluginOutputError
from repbench.core.registry import load_registry
from repbench.core.representation import Representation

_REGISTRY = load_registry()

#: built-in plugins whose saved file loses the capture's background colour (a loaded map then
#: renders white where nothing is hit); a known defect, reported, not a rule
KNOWN_BACKGROUND_LOSS = {
    "octree": "the .ot file has no field for the background; a loaded octree renders white",
}


@pytest.mark.parametrize(
    "name",
    _REGISTRY.names() or [pytest.param("none", marks=pytest.mark.skip(reason="no plugins registered"))],
)
class TestRegisteredPlugins(ConformanceSuite):
    @pytest.fixture
    def rep_cls(self, name: str) -> type[Representation]:
        return _REGISTRY.get(name)

    def test_loaded_render_keeps_background(
        self, grey_built: Representation, tmp_path: Path, request: pytest.FixtureRequest
    ) -> None:
        if grey_built.name in KNOWN_BACKGROUND_LOSS:
            # strict: once the plugin keeps its background this XPASSes and fails, so the entry goes
            request.applymarker(pytest.mark.xfail(strict=True, reason=KNOWN_BACKGROUND_LOSS[grey_built.name]))
        super().test_loaded_render_keeps_background(grey_built, tmp_path)


def test_builtin_plugins_all_load() -> None:
    # a built-in plugin that fails to import is a bug here, not a third-party problem
    assert [e.error for e in _REGISTRY.errors] == []


# ----------------------------------------------------------------------------- a plugin author's mistakes
class TestGoodBall(ConformanceSuite):
    """The correct plugin that each mistake below copies, so each failure is its mistake's."""

    representation = GoodBall


SUITE = ConformanceSuite()


def _built(cls: type[Representation]) -> Representation:
    rep = cls(cls.profile_params("smoke"))
    rep.build(tiny_captures())
    return rep


def test_the_captures_are_not_square() -> None:
    # a render with height and width swapped only shows on images that are not square
    assert tiny_captures().image_size == TINY_SIZE and TINY_SIZE[0] != TINY_SIZE[1]


@pytest.mark.parametrize(
    ("cls", "message"),
    [
        (
            Uint8Render,
            "render() returned rgb of dtype uint8, shape (H, W, 3) = (24, 32, 3); expected float32 "
            "in [0, 1] of shape (24, 32, 3) (height, width, 3) (0-255 colours? return float32 / 255)",
        ),
        (
            Float64Render,
            "render() returned rgb of dtype float64, shape (H, W, 3) = (24, 32, 3); expected float32 "
            "in [0, 1] of shape (24, 32, 3) (height, width, 3) (cast with .astype(np.float32))",
        ),
        (
            SwappedRender,
            "render() returned rgb of dtype float32, shape (H, W, 3) = (32, 24, 3); expected float32 "
            "in [0, 1] of shape (24, 32, 3) (height, width, 3) (height and width swapped? an image "
            "is (camera.height, camera.width))",
        ),
    ],
)
def test_a_wrong_render_says_what_it_got_and_what_was_expected(
    cls: type[Representation], message: str
) -> None:
    with pytest.raises(PluginOutputError) as info:
        SUITE.test_render(_built(cls), tiny_captures())
    assert str(info.value) == message


def test_a_sidecar_beside_the_saved_map_fails(tmp_path: Path) -> None:
    with pytest.raises(PluginOutputError, match=r"save\(map\.npy\) also wrote map\.json beside it"):
        SUITE.test_save_load_round_trip(_built(SidecarSave), tiny_captures(), tmp_path)


def test_a_file_written_one_folder_up_or_in_the_working_directory_fails(tmp_path: Path) -> None:
    class UpSave(GoodBall):
        def save(self, path: str | os.PathLike[str]) -> Path:
            (Path(path).parent.parent / "notes.txt").write_text("radius")
            return super().save(path)

    class CwdSave(GoodBall):
        def save(self, path: str | os.PathLike[str]) -> Path:
            Path("map.log").write_text("saved")
            return super().save(path)

    with pytest.raises(PluginOutputError, match=r"also wrote \.\./notes\.txt beside it"):
        save_alone(_built(UpSave), tmp_path / "up")
    with pytest.raises(PluginOutputError, match=r"also wrote map\.log in the working directory"):
        save_alone(_built(CwdSave), tmp_path / "cwd")


def test_a_bare_exception_from_load_fails(tmp_path: Path) -> None:
    garbage, truncated = tmp_path / "garbage", tmp_path / "truncated"
    garbage.mkdir()
    truncated.mkdir()
    with pytest.raises(
        pytest.fail.Exception,
        match=r"load\(\) of a file of garbage bytes raised ValueError: .*expected an InputError naming garbage\.npy",
    ):
        SUITE.test_load_rejects_garbage(BareLoad, garbage)
    with pytest.raises(
        pytest.fail.Exception, match=r"load\(\) of the saved map cut to \d+ of its \d+ bytes raised \w+Error"
    ):
        SUITE.test_load_rejects_a_truncated_file(_built(BareLoad), truncated)


def test_an_unbounded_number_and_a_bad_default_fail_the_metadata_test() -> None:
    with pytest.raises(
        AssertionError, match=r"UnboundedParam\.Params\.neighbours: an int parameter needs bounds"
    ):
        SUITE.test_metadata(UnboundedParam)
    with pytest.raises(AssertionError) as info:
        SUITE.test_metadata(BadDefault)
    # once, naming the field, the default and the bound; not once per profile and preset value
    assert str(info.value).splitlines()[0] == (
        "BadDefault.Params.neighbours: the default 0 is outside its own bounds (must be >= 1)"
    )
