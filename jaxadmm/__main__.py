"""`python -m jaxadmm ...` is the `jaxadmm` command."""

from jaxadmm.app.cli import main

raise SystemExit(main())
