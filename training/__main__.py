"""``python -m training``: the ``asym-biped`` command line."""

from training.cli import main

raise SystemExit(main())
