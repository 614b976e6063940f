"""Reports: the tables, figures and Markdown written from a run folder or a sweep folder.

`run_report` writes report.md of one run, `sweep_report` the tables and heatmap of a sweep,
`noise_figure` and `scaling_figure` the per-kind figures; `tables`, `figures` and `paper` (the
paper's published numbers) are shared by them.
"""
