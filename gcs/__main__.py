"""``python -m gcs`` is ``swarm-gcs``."""

from gcs.cli import main

raise SystemExit(main())
