import sys

from tandem.console.cli import main

sys.exit(main())
