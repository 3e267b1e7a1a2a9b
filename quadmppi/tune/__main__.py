"""``python -m quadmppi.tune``: the MPPI search for one physics × model (see quadmppi.tune.search)."""

from quadmppi.tune.search import main

raise SystemExit(main())
