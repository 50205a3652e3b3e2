"""``python -m quadftc.campaign run|report ...``, the same as ``quadftc campaign run|report ...``."""

import sys

from quadftc.campaign.cli import main

if __name__ == "__main__":
    sys.exit(main())
