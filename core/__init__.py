"""repbench's public API for plugin authors: the contract, the registry hook, the capture model.

A plugin needs this one import line::

    from repbench.core import CaptureSet, Representation, RepParams, hookimpl, param, ...

`repbench.core` is the bottom layer (cli -> bench -> datasets -> core; plugins -> core) and
importing it is cheap: numpy and pluggy, no torch, Open3D, SciPy or matplotlib (a test keeps
it so); heavy libraries are imported inside the functions that use them. The conformance
suite needs pytest and stays a module of its own: `repbench.core.conformance`.

`__all__` is the plugin author's surface: the contract (`Representation`, `RepParams`,
`param`, the capability protocols, the incremental stream), the registry hook, the capture
model, the output checks, the errors a plugin raises and the geometry helpers the shipped
plugins use. What the harness uses besides (`load_registry`, `contract_problems`,
`analytic_captures`, the atomic writers, the metrics) is imported from its own module
(`repbench.core.registry`, `repbench.core.representation`, ...).
"""

from __future__ import annotations

from repbench.core import progress
from repbench.core.atomic import atomic_path
from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet, GroundTruth
from repbench.core.errors import InputError, ParamError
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
from repbench.core.outputs import check_render, check_saved
from repbench.core.params import RepParams, param
from repbench.core.registry import Registry
from repbench.core.representation import (
    Distance,
    HasQueryReference,
    HasStats,
    HasSurface,
    Profiles,
    RateDistortion,
    Renderable,
    Representation,
    check_points,
)
from repbench.core.resources import Resources

__all__ = [
    "Camera",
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
    "ParamError",
    "Profiles",
    "RateDistortion",
    "Registry",
    "Renderable",
    "RepParams",
    "Representation",
    "Resources",
    "atomic_path",
    "check_points",
    "check_render",
    "check_saved",
    "hookimpl",
    "integrate_all",
    "param",
    "progress",
    "ray_box",
    "sample_surface",
    "slab_intervals",
    "stream_frames",
    "stream_header",
    "stream_order",
    "unproject_views",
]
