"""Shared helpers of the test suite (not tests themselves; pytest collects nothing here).

``pyproject.toml`` puts ``tests/`` on pytest's ``pythonpath``, so a test imports these as
``from support.helix import Helix``; no test edits the import path.

- :mod:`support.clihelp` — run the ``samara`` entry point in process, check the one error line.
- :mod:`support.synthetic_run` — a run folder built independently of the stages (report/export).
- :mod:`support.helix` — closed-form helical flights and their per-revolution truth (flap/trim).
- :mod:`support.sysid_cases` — the shipped model's parameters and its reference simulations (sysid).
"""
