"""Evaluation of the product on recorded drives: the paper's experiments as commands.

- :mod:`odonetlab.evaluation.schedule`: the mimic GNSS outages (offset + k * period, duration).
- :mod:`odonetlab.evaluation.metrics`: horizontal error at the GNSS antenna, per-outage maxima, the
  RMS over outages, the share of the distance travelled, and the issue's JSON blocks.
- :mod:`odonetlab.evaluation.runner`: replays a drive through the daemon's own processing core
  (drive -> recording bytes -> :class:`odonetd.core.ProcessingCore`) in one aiding mode and
  returns what the core estimated, sample by sample.
- :mod:`odonetlab.evaluation.experiments`: the speed and outage experiments (the issue's JSON).
- :mod:`odonetlab.evaluation.diagnosis`: per outage, the network's speed error, the pseudo-odometer
  scale/offset entering it and the bus speed error (why an aiding mode does or does not help).
- :mod:`odonetlab.evaluation.tables` / :mod:`odonetlab.evaluation.plots`: readable tables and PNG
  figures (matplotlib is imported by ``plots`` only).

``tools/evaluate.py`` is the command line (``speed`` and ``outages``).
"""
