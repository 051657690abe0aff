"""``python -m agent`` is ``swarm-agent``."""

from agent.cli import main

raise SystemExit(main())
