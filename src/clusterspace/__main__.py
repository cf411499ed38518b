"""``python -m clusterspace`` runs the command line."""

from clusterspace.cli import main

raise SystemExit(main())
