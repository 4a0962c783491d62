"""``python -m app.cli``: the same as the ``cagenet`` command."""

from app.cli import main

raise SystemExit(main())
