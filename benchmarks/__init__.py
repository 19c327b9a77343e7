"""Benchmarks behind `april bench NAME` that measure the dashboard (server, load, web, viewer); each writes results/NAME.json and .md."""
