"""``python -m service`` is the same as the ``roadfriction`` console script."""

from service.cli import main

raise SystemExit(main())
