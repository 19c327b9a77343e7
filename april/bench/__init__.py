"""Benchmarks behind `april bench NAME`: each module has ``run(quick: bool) -> dict`` and writes results/."""
