import sys

from baxter_pour.cli import main

sys.exit(main())
