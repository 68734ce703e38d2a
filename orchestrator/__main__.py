import sys

SETUP = ("the tool runs on the Debian packages `make setup` installs: run it with /usr/bin/python3, "
         "e.g. /usr/bin/python3 -m orchestrator --help")

try:
    from orchestrator.cli import main
except ImportError as e:
    print(f"error: {sys.executable} cannot import {e.name or e}; {SETUP}", file=sys.stderr)
    sys.exit(2)

sys.exit(main())
