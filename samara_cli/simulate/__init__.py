"""Synthetic samara flights with known truth (``samara simulate``).

Modules:

- :mod:`~samara_cli.simulate.truth`    FlightSpec, Flight, simulate_flight: the truth model
- :mod:`~samara_cli.simulate.dynamics`    Eq. 25 matrices (Table 2), exact discretisation, blocked recursion, LQR
- :mod:`~samara_cli.simulate.inputs`   collective input shapes (step, impulse, doublet, 3-2-1-1, multisine)
- :mod:`~samara_cli.simulate.measure`  Measurement: noise, dropouts, label swaps, input delay
- :mod:`~samara_cli.simulate.geometry` wing orientation, quaternions, Hermite interpolation
- :mod:`~samara_cli.simulate.revtruth` per-revolution truth
- :mod:`~samara_cli.simulate.truthdoc` the truth.json document
- :mod:`~samara_cli.simulate.writers`  every ingest format, the θ0 input CSV, truth.json
- :mod:`~samara_cli.simulate.samples`  the flights of ``sample_logs/``
"""
