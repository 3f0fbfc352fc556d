import sys

from indoordepth.demo.run import main

sys.exit(main())
