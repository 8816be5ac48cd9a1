"""The navigator's aiding sources, one module each (as PX4 EKF2 keeps one file per aid source).

Each is a mixin of :class:`odonetd.nav.navigator.Navigator`: it initialises the state it owns
(``_init_*``), forms its measurement from :mod:`odonetd.nav.updates` and applies it through the
gated update of :mod:`odonetd.nav.aiding.gating`.
"""
