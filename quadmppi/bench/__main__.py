"""``python -m quadmppi.bench sim|mppi|executor``: the benchmarks."""

from quadmppi.bench.sim import main

raise SystemExit(main())
