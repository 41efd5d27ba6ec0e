import os
import tempfile

import matplotlib
import torch

matplotlib.use("Agg")
# SB3 creates an `SB3-<timestamp>` log folder per learn() unless SB3_LOGDIR is set: keep them out of the tree.
os.environ.setdefault("SB3_LOGDIR", tempfile.mkdtemp(prefix="sb3-meta-tests-"))
# The models under test are tiny: torch's intra-op threads only add contention on two shared cores (6x slower
# seen here). Set once for the whole session and never changed back (see tests/sb3_meta/test_baselines.py).
torch.set_num_threads(1)
