import sys

from forcectl.cli.main import main

sys.exit(main())
