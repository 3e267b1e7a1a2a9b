"""``python -m quadmppi.bench sim|mppi``: the benchmarks."""

from quadmppi.bench.sim import main

raise SystemExit(main())
