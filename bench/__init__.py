"""Benchmarks and quality measurements (not tests): run from the repository root as
``python -m bench.run`` (``make bench``), ``python -m bench.quality`` (``make quality``) and
``python -m bench.quality_helpers`` (``make quality-helpers``). See bench/README.md."""
