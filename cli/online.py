"""The options of an online run (`repbench run --online`, `repbench sweep --online`).

`--online` feeds each plugin the capture's train frames one at a time (`bench.streaming`)
instead of building its map in one batch; the other options say under which clocks, at what
frame rate, how often the anytime scores are taken and whether the batch map is built beside
it for comparison.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import click

from repbench.bench.harness.online import OnlineOptions
from repbench.bench.harness.streaming import CLOCKS, Clock
from repbench.core.errors import InputError

F = TypeVar("F", bound=Callable[..., Any])


def online_options(fn: F) -> F:
    """Add --online, --clock, --fps, --checkpoint-every and --batch-baseline/--no-batch-baseline."""
    decorators = [
        click.option(
            "--online",
            is_flag=True,
            help="Build each map frame by frame along the capture's path (timestamp order), "
            "measuring per-frame latency, memory and size, and quality at checkpoints.",
        ),
        click.option(
            "--clock",
            type=click.Choice([*CLOCKS, "both"]),
            default=None,
            help="[default: both] fast: every frame, as fast as the mapper can; realtime: frames arrive at the "
            "capture's rate and a busy mapper drops them (the row gives the share kept); both: "
            "fast, then realtime (the row's metrics are the realtime map's).",
        ),
        click.option(
            "--fps",
            type=click.FloatRange(0.01, 10_000),
            default=None,
            help="Arrival rate of the realtime clock in frames per second (default: the "
            "capture's timestamps; 10 Hz for a capture without them).",
        ),
        click.option(
            "--checkpoint-every",
            type=click.IntRange(1, 1_000_000),
            default=None,
            help="[default: 10] Score the growing map (held-out PSNR, F-score, distance) after every this "
            "many frames; the scoring is off the mapper's clock.",
        ),
        click.option(
            "--batch-baseline/--no-batch-baseline",
            default=None,
            help="[default: on] Also build each plugin's batch map and give the online-minus-batch difference "
            "of each headline metric.",
        ),
    ]
    for decorate in reversed(decorators):
        fn = decorate(fn)
    return fn


def online_from_options(
    online: bool,
    clock: str | None,
    fps: float | None,
    checkpoint_every: int | None,
    batch_baseline: bool | None,
) -> OnlineOptions | None:
    """The `OnlineOptions` the flags ask for, or None for a batch run.

    Raises:
        InputError: an online option given without --online (it would be silently ignored).
    """
    if not online:
        given = [
            name
            for name, value in (
                ("--clock", clock),
                ("--fps", fps),
                ("--checkpoint-every", checkpoint_every),
                ("--batch-baseline/--no-batch-baseline", batch_baseline),
            )
            if value is not None
        ]
        if given:
            raise InputError(f"{', '.join(given)} only apply to an online run: add --online")
        return None
    clocks: tuple[Clock, ...] = CLOCKS if clock in (None, "both") else (cast(Clock, clock),)
    return OnlineOptions(
        clocks=clocks,
        fps=fps,
        checkpoint_frames=10 if checkpoint_every is None else checkpoint_every,
        batch_baseline=True if batch_baseline is None else batch_baseline,
    )
