"""Benchmarks behind ``mvfm bench NAME``: one module per benchmark with ``add_arguments`` and ``run``."""
