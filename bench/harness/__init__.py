"""Build and measure each plugin in its own process, with a time limit.

`job` says what runs and under which limits, `parent` supervises the child process (limits,
memory, progress, the failed row of a crash), `child` builds, saves and measures the map in
that process, `measurements` scores it (images, geometry) and `distance` scores a distance
map.
"""
