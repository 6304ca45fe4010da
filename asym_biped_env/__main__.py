"""``python -m asym_biped_env``: the ``asym-biped`` command line.

The one import from ``training`` inside ``asym_biped_env``, and nothing imports this module: the
command line needs every package, and it lives in ``training.cli`` (see the import-linter
contracts in ``pyproject.toml``).
"""

from training.cli import main

raise SystemExit(main())
