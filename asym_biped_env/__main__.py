"""Allow ``python -m asym_biped_env``."""

from asym_biped_env.cli import main

raise SystemExit(main())
