"""``python -m quadmppi.pipeline NOTEBOOK EXECUTED.ipynb ...``: run one notebook stage."""

from quadmppi.pipeline.runner import main

raise SystemExit(main())
