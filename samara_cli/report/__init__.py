"""Pictures and Foxglove logs of a run folder (``samara report``, ``samara export``).

Modules:

- :mod:`~samara_cli.report.run`: load a run folder's artifacts defensively (missing/corrupt ones noted);
- :mod:`~samara_cli.report.figures`: data quality, 3-D track, Fig. 7 (turn), Fig. 8 (states);
- :mod:`~samara_cli.report.figures_model`: Fig. 9 (equation/output error) and residual autocorrelation;
- :mod:`~samara_cli.report.model_view`: model.json as the report reads it (Table 2, A/B, biases, zeros...);
- :mod:`~samara_cli.report.modelfit`: model outputs recomputed from A, B and the trim table;
- :mod:`~samara_cli.report.html`: the self-contained report.html;
- :mod:`~samara_cli.report.foxglove`: Foxglove JSON schemas, pose messages, ``extra_channels``;
- :mod:`~samara_cli.report.scene`: SceneUpdate primitives as JSON text;
- :mod:`~samara_cli.report.export`: the Foxglove-ready MCAP of a run folder.

Nothing here is imported by the stages; matplotlib and scipy are imported inside functions.
"""
