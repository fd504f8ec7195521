"""occbench's torch baselines (import name ``occbench_baselines``; the folder is ``baselines/``).

Installed with the ``baselines`` extra. Baselines depend on occbench's public API, never the reverse;
occbench finds them through the ``occbench.baselines`` entry-point group declared in pyproject.toml.
"""
