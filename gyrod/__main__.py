import sys

from gyrod.cli import main

sys.exit(main())
