"""The bad-input corpus generator (issue 9): :mod:`support.corpus.make` writes
``tests/bad_inputs/corpus/`` and ``manifest.json``; ``tests/test_bad_inputs.py`` runs the cases and
checks that the generator still reproduces them."""
