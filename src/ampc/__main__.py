"""``python -m ampc`` runs the command line."""

from ampc.cli import main

raise SystemExit(main())
