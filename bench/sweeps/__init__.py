"""Sweeps: many runs of the harness over a grid of build parameters, noise levels or capture sizes.

`grid` is the parameter sweep and its resumable loop, `noise` the sensor-noise sweep, `scaling`
the scaling sweep; `tasks` and `executors` run the tasks on local threads, `ray_executor` on a
Ray cluster (`capture_pack` ships the capture to its nodes).
"""
