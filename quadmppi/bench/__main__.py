"""``python -m quadmppi.bench sim|mppi|executor|pareto``: the benchmarks."""

from quadmppi.bench.sim import main

raise SystemExit(main())
