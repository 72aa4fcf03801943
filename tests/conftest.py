"""Suite-wide settings.

One intra-op thread for torch and BLAS, as the ``pnp`` command sets (app/cli.py): the solver's
tensors are small and several threads oversubscribe a shared 2-core machine. Set before any
test module imports torch.
"""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
