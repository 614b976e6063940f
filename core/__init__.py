"""repbench's public API for plugin authors: the contract, the registry hook, the capture model.

A plugin needs this one import line::

    from repbench.core import CaptureSet, Representation, RepParams, hookimpl, param, ...

`repbench.core` is the bottom layer (cli -> bench -> datasets -> core; plugins -> core) and
importing it is cheap: numpy and pluggy, no torch, Open3D, SciPy or matplotlib (a test keeps
it so); heavy libraries are imported inside the functions that use them. The conformance
suite needs pytest and stays a module of its own: `repbench.core.conformance`.
"""

from __future__ import annotations

from repbench.core import geometry, metrics, progress
from repbench.core.analytic import analytic_captures
from repbench.core.atomic import atomic_dir, atomic_path, file_in_the_way, write_bytes, write_json, write_text
from repbench.core.camera import Camera, look_at
from repbench.core.captures import CaptureSet, GroundTruth
from repbench.core.errors import CaptureError, InputError, ParamError
from repbench.core.geometry import DepthPoints, ray_box, sample_surface, slab_intervals, unproject_views
from repbench.core.hookspecs import hookimpl
from repbench.core.incremental import (
    Frame,
    FrameGate,
    Incremental,
    integrate_all,
    stream_frames,
    stream_header,
    stream_order,
)
from repbench.core.outputs import PluginOutputError, check_render, check_saved
from repbench.core.params import ParamInfo, RepParams, declaration_problems, param
from repbench.core.registry import LoadError, Registry, load_registry
from repbench.core.representation import (
    CAPABILITIES,
    PROFILES,
    Distance,
    HasQueryReference,
    HasStats,
    HasSurface,
    Profiles,
    RateDistortion,
    Renderable,
    Representation,
    capabilities,
    check_points,
    contract_problems,
    distance_is_signed,
)
from repbench.core.resources import Resources

__all__ = [
    "CAPABILITIES",
    "PROFILES",
    "Camera",
    "CaptureError",
    "CaptureSet",
    "DepthPoints",
    "Distance",
    "Frame",
    "FrameGate",
    "GroundTruth",
    "HasQueryReference",
    "HasStats",
    "HasSurface",
    "Incremental",
    "InputError",
    "LoadError",
    "ParamError",
    "ParamInfo",
    "PluginOutputError",
    "Profiles",
    "RateDistortion",
    "Registry",
    "Renderable",
    "RepParams",
    "Representation",
    "Resources",
    "analytic_captures",
    "atomic_dir",
    "atomic_path",
    "capabilities",
    "check_points",
    "check_render",
    "check_saved",
    "contract_problems",
    "declaration_problems",
    "distance_is_signed",
    "file_in_the_way",
    "geometry",
    "hookimpl",
    "integrate_all",
    "load_registry",
    "look_at",
    "metrics",
    "param",
    "progress",
    "ray_box",
    "sample_surface",
    "slab_intervals",
    "stream_frames",
    "stream_header",
    "stream_order",
    "unproject_views",
    "write_bytes",
    "write_json",
    "write_text",
]
