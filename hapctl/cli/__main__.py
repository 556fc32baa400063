import sys

from hapctl.cli import main

sys.exit(main())
