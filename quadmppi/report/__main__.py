"""``python -m quadmppi.report check PAGE.html``: list the problems of a rendered page."""

from quadmppi.report.check import main

raise SystemExit(main())
