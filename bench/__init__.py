"""repbench bench: runs registered plugins in child processes and measures them.

The layer between the contract (`repbench.core`) and the command line (`repbench.cli`):
the harness (one child per build, time and memory limits), result folders, sweeps and their
executors, and the Markdown/HTML reports with their figures. It knows no plugin by name.
"""
