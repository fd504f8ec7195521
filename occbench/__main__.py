"""``python -m occbench``."""

from occbench.cli import main

main()
