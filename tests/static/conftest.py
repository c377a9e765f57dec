"""Static-stage tests run torch single-threaded.

Their batches are small (1-20 subjects, one frame each in the fit), where intra-op
threads only add synchronisation; on the shared 2-core machine a busy second core
made a one-subject call ~20x slower with 2 threads than with 1.  The previous
setting is restored after each test.
"""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True)
def _single_thread():
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(prev)
