"""The repository's benchmarks and drills (`python -m benchmarks.<name>`): measured figures for
the docs and the closing notes. Not installed with the product; nothing in ``controller`` or
``server`` imports them (an import-linter contract), ``rehab faults`` and ``rehab bench --tls``
run them as processes from a checkout (:func:`controller.cli.run_benchmark`)."""
