"""samara: a flight-log pipeline from motion-capture logs of a robotic samara to a
validated linear flight-dynamics model.

Stages (one module each, pure functions on numpy arrays): ``ingest`` -> ``pose`` ->
``velocity`` -> ``flap`` -> ``trim`` -> ``sysid``. File formats live in
``samara_cli.formats`` (raw marker logs) and ``samara_cli.artifacts`` (Parquet/MCAP tables).
"""

__version__ = "0.1.0"
