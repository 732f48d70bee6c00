"""``python -m derg_ros.campaign``: :mod:`derg_ros.campaign.cli`."""

import sys

from derg_ros.campaign.cli import main

sys.exit(main())
