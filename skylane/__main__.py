import sys

from skylane.cli import main

sys.exit(main())
