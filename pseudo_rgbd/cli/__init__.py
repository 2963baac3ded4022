"""Command-line interface: `pseudo-rgbd <command>`; one module per command group."""
