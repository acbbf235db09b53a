"""`python -m wmrtrack`: the same as the `wmrtrack` command."""

from .cli import main

raise SystemExit(main())
