import sys

from diffforce.cli import main

sys.exit(main())
