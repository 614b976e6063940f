"""Online mapping of a trained plugin in real time: held-out PSNR against the mapper's clock.

Emulates a robot's mapper at the capture's frame rate with iSDF's rule: frames arrive at
their timestamps; the mapper integrates one frame (`Incremental.integrate`), and the next
frame it gets is the latest that has arrived by then (frame int(elapsed * fps)); the frames
that arrived while it was busy are dropped. When no new frame has arrived the mapper waits
for the next one. After the last frame the mapper keeps training on its buffer (`refine`)
for `--after` seconds (all of them, so the curve shows where it levels off). Checkpoints
every `--every` seconds of mapper time render the held-out views (the interpolation test
views, and the extrapolation views apart); their time is off the mapper's clock.

The clock is the process's CPU seconds (torch runs on the plugin's `threads`, 1 by default,
so this is the mapper's own compute), not wall seconds: on a machine shared with other jobs
the wall clock would charge the mapper for their load. `--clock wall` takes the wall clock.

Make the capture first (a mobile base's loop, 100 train frames at 10 Hz):

    repbench capture /tmp/mobile --path mobile --views 111
    .venv/bin/python benchmarks/neural_online.py /tmp/mobile hash_nerf
    .venv/bin/python benchmarks/neural_online.py /tmp/mobile gaussian_splats --after 60
    .venv/bin/python benchmarks/neural_online.py /tmp/mobile hash_nerf --set online_steps_per_frame=8

Prints one line per checkpoint (mapper seconds, phase, frames kept so far, buffer, steps,
PSNR dB), then a summary: the fraction of frames kept, the PSNR when the last frame has been
integrated, when (mapper seconds after the last frame's arrival) the `--target` was reached,
and the CPU model.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from typing import Any

import numpy as np


def cpu_model() -> str:
    """The CPU's model name (Linux /proc/cpuinfo; else the platform's processor string)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def parse_sets(items: list[str]) -> dict[str, Any]:
    """`field=value` overrides, values read as JSON where they parse (numbers, true), else text."""
    out: dict[str, Any] = {}
    for item in items:
        key, _, value = item.partition("=")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


class Evaluator:
    """Mean per-view PSNR (dB) of renders of the held-out views against their targets."""

    def __init__(self, captures: Any) -> None:
        self.captures = captures
        self.groups = {
            "test": [int(i) for i in captures.test],
            "extrap": [int(i) for i in captures.extrapolation],
        }
        self.targets = {k: [captures.target_rgb(i) for i in v] for k, v in self.groups.items()}

    def __call__(self, rep: Any) -> dict[str, float]:
        from repbench.core.metrics import psnr_per_view

        out = {}
        for k, views in self.groups.items():
            if views:
                preds = np.stack([rep.render(self.captures.cameras[i])[0] for i in views])
                out[k] = float(np.mean(psnr_per_view(preds, np.stack(self.targets[k]))))
        return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    from repbench.core.incremental import stream_frames, stream_header
    from repbench.core.registry import load_registry
    from repbench.datasets.formats import load_captures

    captures = load_captures(args.capture)
    cls = load_registry().get(args.plugin)
    params = cls.profile_params(args.profile).replace(**parse_sets(args.set))
    rep = cls(params)
    frames = list(stream_frames(captures))
    times = np.array([f.timestamp for f in frames])
    evaluate = Evaluator(captures)
    now = time.process_time if args.clock == "cpu" else time.perf_counter
    rows: list[dict[str, Any]] = []

    def checkpoint(clock: float, phase: str, kept: int) -> dict[str, float]:
        psnr = evaluate(rep)  # off the mapper's clock
        row = {"t": round(clock, 2), "phase": phase, "kept": kept, "buffer": rep.buffer_frames}
        row.update(steps=_steps(rep), **{k: round(v, 2) for k, v in psnr.items()})
        rows.append(row)
        print(json.dumps(row), flush=True)
        return psnr

    rep.begin(stream_header(captures))
    clock = float(times[0])  # mapper seconds since the stream's start
    next_eval = clock + args.every
    k, kept, latencies = 0, 0, []
    while k < len(frames):
        clock = max(clock, float(times[k]))  # idle: wait for the frame to arrive
        c0 = now()
        rep.integrate(frames[k])
        dt = now() - c0
        latencies.append(dt)
        clock += dt
        kept += 1
        if k == len(frames) - 1:
            break
        if clock >= next_eval:
            checkpoint(clock, "stream", kept)
            next_eval = clock + args.every
        # iSDF's rule: the latest frame that has arrived by now, at least the next one
        k = max(k + 1, int(np.searchsorted(times, clock, side="right")) - 1)
    t_last = float(times[-1])
    clock_at_last = clock
    at_last = checkpoint(clock, "last", kept)
    reached = clock - t_last if at_last.get("test", 0.0) >= args.target else None
    while clock - t_last < args.after:
        c0 = now()
        rep.refine(args.refine_steps)
        clock += now() - c0
        if clock >= next_eval:
            psnr = checkpoint(clock, "after", kept)
            next_eval = clock + args.every
            if reached is None and psnr.get("test", 0.0) >= args.target:
                reached = clock - t_last
    lat = np.array(latencies)
    return {
        "plugin": args.plugin,
        "params": parse_sets(args.set),
        "clock": args.clock,
        "frames": len(frames),
        "kept": kept,
        "kept_fraction": round(kept / len(frames), 3),
        "latency_s_median": round(float(np.median(lat)), 4),
        "latency_s_p95": round(float(np.percentile(lat, 95)), 4),
        "last_frame_at_s": round(t_last, 2),
        "psnr_at_last_frame": {k: round(v, 2) for k, v in at_last.items()},
        "mapper_s_at_last_frame": round(clock_at_last, 2),
        "target_db": args.target,
        "target_reached_after_s": None if reached is None else round(reached, 2),
        "size_bytes": rep.size(),
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "load": round(os.getloadavg()[0], 2),
    }


def _steps(rep: Any) -> int:
    online = getattr(rep, "_online", None)
    return int(getattr(online, "steps", 0))


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("capture", help="a capture folder (repbench capture ... --path mobile)")
    ap.add_argument("plugin", choices=("hash_nerf", "gaussian_splats"))
    ap.add_argument("--profile", default="quick", help="the params' profile (default quick)")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="a param override")
    ap.add_argument("--after", type=float, default=30.0, help="mapper seconds to train after the last frame")
    ap.add_argument("--every", type=float, default=1.0, help="mapper seconds between checkpoints")
    ap.add_argument("--target", type=float, default=26.0, help="held-out PSNR dB whose time is reported")
    ap.add_argument("--refine-steps", type=int, default=5, help="steps per refine call after the stream")
    ap.add_argument("--clock", choices=("cpu", "wall"), default="cpu")
    args = ap.parse_args(argv)
    summary = run(args)
    print("summary", json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
