"""``python -m sb3_ctd``: the ``sb3-ctd`` command."""

from sb3_ctd.cli import main

raise SystemExit(main())
