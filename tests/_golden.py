"""When golden capture bytes can be compared on this machine.

A few tests pin a capture's files to the sha256 they had on an older commit (that a feature's
default leaves them byte-identical). Those bytes come from PyPI's PyBullet (TinyRenderer) and
NumPy's float arithmetic, whose last bits may differ on another CPU (SIMD paths of the math
functions, FMA). `require_reference_machine()` renders a fixed scene with PyBullet alone and
samples a box with trimesh alone, no repbench code: if those bytes differ from the reference
machine's, the golden hashes say nothing about repbench here, and the test is skipped with the
reason. The same-run comparisons (noise off against a default capture made now) still run.
"""

from __future__ import annotations

import functools
import hashlib

import numpy as np
import pytest

#: canary sha256 on the machine that recorded the golden hashes (2-core Xeon, pybullet 3.2.x)
REFERENCE_CANARY = "5197de7eb8f03013e30b0f7a66b110be86989a1780a717093f852e062b6ad85f"


@functools.cache
def machine_canary() -> str:
    """sha256 of a 32x32 TinyRenderer image and depth of pybullet_data's r2d2, and of trimesh's
    seeded surface samples of a box, with NumPy trigonometry on the way."""
    import pybullet as p
    import pybullet_data
    import trimesh

    client = p.connect(p.DIRECT)
    try:
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client)
        p.loadURDF("r2d2.urdf", physicsClientId=client)
        a = np.linspace(0.1, 1.4, 7)
        eye = [4.0 * float(np.cos(a[3])), 4.0 * float(np.sin(a[3])), 1.5]
        view = p.computeViewMatrix(eye, [0, 0, 0.4], [0, 0, 1], physicsClientId=client)
        proj = p.computeProjectionMatrixFOV(17.7, 1.0, 0.05, 50.0, physicsClientId=client)
        _, _, rgb, depth, _ = p.getCameraImage(
            32, 32, view, proj, renderer=p.ER_TINY_RENDERER, lightDirection=[0.4, -0.5, 1.0],
            shadow=0, physicsClientId=client,
        )  # fmt: skip
    finally:
        p.disconnect(client)
    pts, _ = trimesh.sample.sample_surface(trimesh.creation.box(extents=[0.4, 0.3, 0.2]), 500, seed=0)
    h = hashlib.sha256()
    for arr in (np.asarray(rgb, np.uint8), np.asarray(depth, np.float32), pts.astype(np.float64), np.sin(a)):
        h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()


def require_reference_machine() -> None:
    """Skip the calling test unless this machine reproduces the reference machine's bytes."""
    got = machine_canary()
    if got != REFERENCE_CANARY:
        pytest.skip(
            f"golden bytes not comparable here: PyBullet/NumPy canary {got[:12]} differs from the "
            f"reference machine's {REFERENCE_CANARY[:12]} (another CPU's float arithmetic)"
        )
