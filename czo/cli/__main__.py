"""``python -m czo.cli``: the ``czo`` command."""

from czo.cli import main

raise SystemExit(main())
