"""repbench core: the Representation contract, the plugin registry, captures, metrics, CLI.

Nothing here does work at import time; heavy libraries are imported where they are used.
"""
