import os
import tempfile

import matplotlib

matplotlib.use("Agg")
# SB3 creates an `SB3-<timestamp>` log folder per learn() unless SB3_LOGDIR is set: keep them out of the tree.
os.environ.setdefault("SB3_LOGDIR", tempfile.mkdtemp(prefix="sb3-meta-tests-"))
