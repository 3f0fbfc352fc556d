import sys

from indoordepth.demo.run import main

if __name__ == "__main__":
    sys.exit(main())
