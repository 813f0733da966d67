"""``python -m appliance.cli``: the ``boomstate`` command (as the demo and the tests start it)."""

import sys

from appliance.cli.main import main

sys.exit(main())
