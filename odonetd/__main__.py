"""``python -m odonetd`` is the ``odonetd`` command."""

from odonetd.cli import main

raise SystemExit(main())
