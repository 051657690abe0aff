"""``python -m sim_vehicle`` is ``swarm-sim``."""

from sim_vehicle.cli import main

raise SystemExit(main())
