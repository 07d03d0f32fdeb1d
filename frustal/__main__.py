import sys

from frustal.cli import main

sys.exit(main())
