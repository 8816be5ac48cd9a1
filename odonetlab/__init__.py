"""The laboratory beside the product: evaluation, training, datasets, the offline mounting.

``odonetd`` is what the daemon, the replay and the demo import; this package is what the tools
(``tools/``) and the tests use to measure it and to make its model, never imported by the
daemon. Every figure it produces runs the daemon's own processing core
(:class:`odonetd.core.ProcessingCore`) on recorded drives, so a number measured here is the
number the vehicle gets.

- :mod:`odonetlab.evaluation`: ``tools/evaluate.py``'s experiments (speed, GNSS outages), the
  installation of a scored box, metrics, tables and figures;
- :mod:`odonetlab.training`: the OdoNet network in torch, its training, export to ONNX with its
  card, and the post-filters the studies compare with the shipped one (needs the ``train`` extra);
- :mod:`odonetlab.speed.dataset`: drives cleaned into 50 Hz windows with speed labels;
  :mod:`odonetlab.speed.metrics`: speed and zero-velocity scores;
- :mod:`odonetlab.faults`: the fault-injection harnesses of the reliability tests;
- :mod:`odonetlab.nav.mounting`: the IMU mounting estimated offline from a whole drive;
  :mod:`odonetlab.nav.replay`: a drive's configuration (lever arms, offline mounting) for the
  navigator studies.
"""
